"""Every link and every repository path named in README.md and docs/*.md exists.

What is checked, in each of those files:

* **Markdown links** ``[text](target)``: a relative ``target`` (not ``http(s)://``, ``mailto:``)
  must exist, resolved against the folder of the file that holds the link. An ``#anchor``
  (``path.md#anchor``, or ``#anchor`` for the same file) must be the GitHub id of one of the
  target file's headings: lower case, punctuation other than ``-`` and ``_`` removed, spaces
  made ``-``, a repeated heading's id suffixed ``-1``, ``-2``, ... Links inside code are not links.
* **Paths in backticks**: every whitespace-separated word of an inline code span and of a fenced
  code block that names a repository file or folder, i.e. whose first component is a top-level
  entry of the repository (``cleanmap_train/...``, ``recipes/...``, ``fixtures/...``,
  ``pyproject.toml``), must exist; ``*`` / ``?`` must match at least one path. A word is first
  stripped of quotes, brackets and trailing punctuation and of a ``key=`` or ``--flag=`` prefix.

Not checked (the rule that keeps outputs and placeholders out):

* outputs of a run, which exist only after a command: anything under ``runs/``, ``eval/results/``,
  ``out/``, ``data/``, ``models/``, ``weights/`` or ``report/``, and paths whose first component
  is not a top-level entry of the repository (``OUT/rejected.jsonl``, ``model/``, ``deploy/report.md``);
* placeholders: a path with a component in capitals (``OUTPUT_DIR``, ``IMAGES``, ``DIR``,
  ``STUDENT_DIR``), except the real file names ``LICENSE``, ``NOTICE`` and ``README.md``, and a
  path with ``{...}`` alternatives, ``<...>``, ``...`` or ``%``;
* bare file names without a folder (``paper.json``, ``single_gpu.yaml``): their folder is named
  in the text around them, not in the name.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: run outputs: a path under one of these exists only after a command ran
OUTPUT_PREFIXES = ("runs/", "eval/results/", "out/", "data/", "models/", "weights/", "report/")
#: real file names in capitals (everything else in capitals is a placeholder)
REAL_CAPITALS = frozenset({"LICENSE", "NOTICE", "README.md"})
_PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*(\.[A-Za-z0-9]+)*$")
_FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
_INLINE_CODE = re.compile(r"(`+)(.+?)\1", re.S)
_LINK = re.compile(r"(?<!!)\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)


def doc_files(root: Path) -> list[Path]:
    """README.md and docs/*.md of the repository at ``root``."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def github_anchor(heading: str) -> str:
    """The id GitHub gives a heading (before de-duplication)."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link in a heading keeps its text
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


def anchors(md: Path) -> set[str]:
    """Every heading id of a markdown file (fenced code is not headings)."""
    seen: dict[str, int] = {}
    out = set()
    for m in _HEADING.finditer(_FENCE.sub("", md.read_text())):
        base = github_anchor(m.group(2))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def _top_level(root: Path) -> set[str]:
    return {p.name for p in root.iterdir() if not p.name.startswith(".")} | {".ci"}


def _path_word(word: str) -> str:
    word = word.strip("'\"()[],;")
    word = word.split("=", 1)[1] if "=" in word and not word.startswith(("/", ".")) else word
    word = word.split("::", 1)[0]
    return word.rstrip(".:,;")


def is_checked_path(word: str, top_level: set[str]) -> bool:
    """Whether a word from code names a repository path that must exist (see the module docstring)."""
    if not word or word.startswith(("/", "-", "~", "$")) or "://" in word:
        return False
    if word.startswith(OUTPUT_PREFIXES) or any(c in word for c in "{}<>%") or "..." in word:
        return False
    if not re.fullmatch(r"[\w.\-/*?+@ü]+", word):
        return False
    parts = [p for p in word.split("/") if p]
    if not parts or parts[0] not in top_level:
        return False
    if "/" not in word and "." not in word:
        return False  # a folder named without a slash ("recipes") is a word, not a path
    if any(_PLACEHOLDER.match(p) and p not in REAL_CAPITALS for p in parts):
        return False
    return True


def _exists(root: Path, word: str) -> bool:
    if any(c in word for c in "*?"):
        return any(root.glob(word.rstrip("/")))
    return (root / word).exists()


def problems(root: Path) -> list[str]:
    """One line per broken link, anchor or named path in README.md and docs/*.md under ``root``."""
    top = _top_level(root)
    out = []
    for md in doc_files(root):
        if not md.is_file():
            continue
        rel = md.relative_to(root)
        text = md.read_text()
        fences = [m.group(0) for m in _FENCE.finditer(text)]
        prose = _FENCE.sub("", text)
        spans = [m.group(2) for m in _INLINE_CODE.finditer(prose)]
        for word in (w for chunk in fences + spans for w in _path_word_list(chunk)):
            if is_checked_path(word, top) and not _exists(root, word):
                out.append(f"{rel}: `{word}` does not exist")
        for m in _LINK.finditer(_INLINE_CODE.sub("", prose)):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (md.parent / path).resolve() if path else md
            if not dest.exists():
                out.append(f"{rel}: link ({target}) points to a missing file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                out.append(f"{rel}: link ({target}): no heading #{anchor} in {dest.relative_to(root)}")
    return out


def _path_word_list(chunk: str) -> list[str]:
    return [_path_word(w) for w in chunk.split()]


def test_docs_links_and_paths_exist():
    assert problems(REPO) == []


def test_readme_is_a_front_page():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert "make test" in text and "make demo" in text
    for page in ("training", "data", "scoring", "deployment", "vlms", "fusion", "results", "method",
                 "architecture"):
        assert f"(docs/{page}.md" in text, page


def test_checker_rules():
    top = {"recipes", "cleanmap_train", "eval", "fixtures", "pyproject.toml"}
    assert is_checked_path("recipes/tiny_cpu.yaml", top)
    assert is_checked_path("cleanmap_train/model/hf_vlm_configs/*.json", top)
    assert is_checked_path("fixtures/real_images/udacity_highway/LICENSE", top)
    assert is_checked_path("pyproject.toml", top)
    for word in ("runs/demo/model", "eval/results/bench_cores.json", "OUTPUT_DIR/pretrain/summary.json",
                 "recipes/STUDENT_DIR", "model/", "deploy/{onnx,onnx_int8}_heldout.jsonl", "paper.json",
                 "https://example.org/recipes/x", "--config"):
        assert not is_checked_path(word, top), word
    assert _path_word("--config_file=recipes/a.yaml),") == "recipes/a.yaml"
    assert github_anchor("Lane questions (the paper's lane pretraining)") == "lane-questions-the-papers-lane-pretraining"
    assert github_anchor("Results of the demo of commit d9e5fd8 (random tower)") == \
        "results-of-the-demo-of-commit-d9e5fd8-random-tower"
    assert github_anchor("What `make demo` runs") == "what-make-demo-runs"
    assert github_anchor("hf_vlm (any transformers vision-language model)") == \
        "hf_vlm-any-transformers-vision-language-model"


@pytest.fixture
def docs_copy(tmp_path):
    """The repository's top level under tmp_path: README.md, docs/, recipes/ and notebooks/ copied
    (the test deletes from them), every other entry a symlink to the real one (read only here)."""
    copied = ("README.md", "docs", "recipes", "notebooks")
    for src in REPO.iterdir():
        if src.name.startswith(".") and src.name != ".ci":
            continue
        if src.name not in copied:
            (tmp_path / src.name).symlink_to(src, target_is_directory=src.is_dir())
        elif src.is_dir():
            shutil.copytree(src, tmp_path / src.name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, tmp_path / src.name)
    return tmp_path


def test_checker_finds_missing_files_links_and_anchors(docs_copy):
    root = docs_copy
    assert problems(root) == []
    (root / "recipes" / "distill_student.yaml").unlink()
    shutil.rmtree(root / "notebooks")
    (root / "docs" / "extra.md").write_text(
        "# Extra\n\nSee [training](training.md#no-such-heading), [gone](gone.md), [self](#extra) "
        "and `cleanmap_train/no_such_module.py`; not `runs/demo/README.md` nor `OUT_DIR/x.json`.\n\n"
        "```bash\ncleanmap train --config recipes/no_such.yaml --output-dir runs/x\n```\n")
    found = problems(root)
    assert any("`recipes/distill_student.yaml` does not exist" in p for p in found), found
    assert "README.md: link (notebooks/README.md) points to a missing file" in found
    assert "docs/extra.md: link (training.md#no-such-heading): no heading #no-such-heading in docs/training.md" in found
    assert "docs/extra.md: link (gone.md) points to a missing file" in found
    assert "docs/extra.md: `cleanmap_train/no_such_module.py` does not exist" in found
    assert "docs/extra.md: `recipes/no_such.yaml` does not exist" in found
    assert not any("#extra" in p or "runs/demo" in p or "OUT_DIR" in p for p in found), found
