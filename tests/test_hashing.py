import hashlib

from cleanmap_train.hashing import update_with_directory, update_with_file


def _digest(d, skip=()):
    return update_with_directory(hashlib.sha256(), d, skip).hexdigest()


def test_a_directory_hash_is_its_paths_and_bytes(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.bin").write_bytes(b"x" * 3_000_000)  # more than one block
    (tmp_path / "sub" / "b.json").write_text("{}")
    want = hashlib.sha256(b"a.bin\0" + b"x" * 3_000_000 + b"sub/b.json\0{}").hexdigest()
    assert _digest(tmp_path) == want
    (tmp_path / "README.md").write_text("notes")
    assert _digest(tmp_path, skip=["README.md"]) == want  # a note about the model is not the model
    assert _digest(tmp_path) != want
    (tmp_path / "sub" / "b.json").rename(tmp_path / "sub" / "c.json")  # same bytes, another name
    assert _digest(tmp_path, skip=["README.md"]) != want


def test_a_file_hash_is_its_bytes(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"abc")
    assert update_with_file(hashlib.sha256(), p).hexdigest() == hashlib.sha256(b"abc").hexdigest()
