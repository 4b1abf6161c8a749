"""``cleanmap annotate push`` against a fake Label Studio API (fake_label_studio.py): the token
exchange, the calls and their bodies, a second push adding nothing, a cut-short push finished
by the next one, and every failure one line."""

import json
import socket

import pytest

from cleanmap_train.annotate import push as push_module
from cleanmap_train.annotate.config import labeling_config
from cleanmap_train.annotate.label_studio import LabelStudio, LabelStudioError, is_personal_access_token
from cleanmap_train.cli import main

from .fake_label_studio import LEGACY, PAT, FakeLabelStudio
from .helpers import clear_day, make_images, score_row, write_jsonl

NAMES = ["a.png", "b.png", "c.png", "sub/d.png", "sub/e.png"]


@pytest.fixture
def files(tmp_path):
    images = tmp_path / "images"
    make_images(images, NAMES)
    scores = write_jsonl(tmp_path / "scores.jsonl", [
        score_row(n, clear_day(blur=k), mass=0.5 + 0.1 * k, c_l=0.2 * k) for k, n in enumerate(NAMES)])
    tasks = tmp_path / "tasks.json"
    assert main(["annotate", "tasks", "--scores", str(scores), "--images", str(images), "--out", str(tasks),
                 "--document-root", str(tmp_path), "--model-version", "cleanmap-m1"]) == 0
    config = tmp_path / "config.xml"
    assert main(["annotate", "config", "--factors", "clear_day", "--out", str(config)]) == 0
    return tasks, config, images


def args(fake, files, *extra, token=PAT):
    tasks, config, images = files
    return ["annotate", "push", "--url", fake.url, "--token", token, "--tasks", str(tasks), "--config", str(config),
            "--title", "fleet ratings", "--local-files-root", str(images), *extra]


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_push_creates_the_project_and_a_second_push_adds_nothing(files, capsys, monkeypatch):
    monkeypatch.setattr(push_module, "IMPORT_BATCH", 2)
    tasks = json.loads(files[0].read_text())
    with FakeLabelStudio() as fake:
        assert main(args(fake, files)) == 0
        out = capsys.readouterr().out
        assert "project 'fleet ratings' (id 1) created with the labeling config" in out
        assert "5 task(s) imported with 5 prediction(s); 0 already in the project" in out
        assert "model version for prelabelling: cleanmap-m1 (set)" in out
        assert out.strip().endswith(f"open {fake.url}/projects/1/")
        assert fake.calls() == [
            ("POST", "/api/token/refresh"), ("GET", "/api/projects"), ("POST", "/api/projects"),
            ("GET", "/api/storages/localfiles"), ("POST", "/api/storages/localfiles"),
            ("POST", "/api/projects/1/import"), ("POST", "/api/projects/1/import"), ("POST", "/api/projects/1/import"),
            ("GET", "/api/projects/1"), ("PATCH", "/api/projects/1")]
        assert {a for _, p, a, _ in fake.requests if p != "/api/token/refresh"} == {"Bearer access-1"}
        bodies = {(m, p): b for m, p, _, b in fake.requests}
        assert bodies["POST", "/api/projects"] == {"title": "fleet ratings",
                                                   "label_config": labeling_config("clear_day")}
        assert fake.storages == [{"project": 1, "path": str(files[2].resolve()), "title": "images",
                                  "use_blob_urls": False, "id": 1, "type": "localfiles"}]
        imported = [b for m, p, _, b in fake.requests if p.endswith("/import")]
        assert [len(b) for b in imported] == [2, 2, 1] and sum(imported, []) == tasks
        assert fake.projects[1]["model_version"] == "cleanmap-m1" and fake.projects[1]["show_collab_predictions"]

        fake.requests.clear()
        assert main(args(fake, files)) == 0
        out = capsys.readouterr().out
        assert "(id 1) already there, same labeling config" in out and "storage" in out and ": already there" in out
        assert "0 task(s) imported with 0 prediction(s); 5 already in the project" in out
        assert "cleanmap-m1 (already set)" in out and "nothing changed; open" in out
        assert [c for c in fake.calls() if c[0] != "GET"] == [("POST", "/api/token/refresh")]
        assert len(fake.tasks[1]) == 5 and len(fake.storages) == 1 and len(fake.projects) == 1


def test_a_cut_short_push_is_finished_by_the_next(files, capsys):
    tasks = json.loads(files[0].read_text())
    with FakeLabelStudio(page_size_max=2) as fake:  # the task list comes in pages of 2
        fake.add_project("fleet ratings", labeling_config("clear_day"), tasks[:3])
        fake.add_project("fleet ratings (old)", labeling_config("night"))  # the title filter matches substrings
        argv = ["annotate", "push", "--url", fake.url, "--token", PAT, "--tasks", str(files[0]),
                "--factors", "clear_day", "--title", "fleet ratings"]  # the config made, no storage asked for
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert "2 task(s) imported with 2 prediction(s); 3 already in the project" in out
        assert [t["data"]["path"] for t in fake.tasks[1]] == [t["data"]["path"] for t in tasks]
        assert [p for m, p, _, _ in fake.requests if m == "POST"] == ["/api/token/refresh", "/api/projects/1/import"]
        assert fake.projects[1]["model_version"] == "cleanmap-m1" and fake.tasks[2] == []


def test_a_legacy_token_is_sent_as_it_is(files, capsys):
    assert not is_personal_access_token(LEGACY) and is_personal_access_token(PAT)
    with FakeLabelStudio() as fake:
        assert main(args(fake, files, token=LEGACY)) == 0
        assert {a for _, _, a, _ in fake.requests} == {f"Token {LEGACY}"} and fake.accesses == 0
    with FakeLabelStudio(legacy_enabled=False) as fake:
        assert main(args(fake, files, token=LEGACY)) == 2
        err = one_line_error(capsys)
        assert f"GET {fake.url}/api/projects?" in err and "401, the legacy token was refused" in err
        assert "legacy token authentication has been disabled" in err


def test_an_expired_access_token_is_exchanged_again(files, capsys):
    with FakeLabelStudio() as fake:
        ls = LabelStudio(fake.url, PAT)
        assert ls.call("GET", "/api/projects", page=1)["results"] == []
        fake.expired.add("access-1")
        assert ls.call("GET", "/api/projects", page=1)["results"] == []
        assert fake.accesses == 2 and fake.requests[-1][2] == "Bearer access-2"


@pytest.mark.parametrize("case", ["bad token", "unreachable", "not json", "other config", "no url", "storage"])
def test_failures_are_one_line(files, capsys, monkeypatch, case):
    with FakeLabelStudio() as fake:
        argv = args(fake, files, token="eyJx.eyJy.bad" if case == "bad token" else PAT)
        if case == "unreachable":
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            argv[argv.index("--url") + 1] = f"http://127.0.0.1:{port}"
        if case == "not json":
            fake.broken = "/api/projects"
        if case == "other config":
            fake.add_project("fleet ratings", labeling_config("night"))
        if case == "storage":
            fake.document_root = "/srv/label-studio"
        if case == "no url":
            monkeypatch.delenv("LABEL_STUDIO_URL", raising=False)
            del argv[argv.index("--url"):argv.index("--url") + 2]
        assert main(argv) == 2
        err = one_line_error(capsys)
        assert {"bad token": f"POST {fake.url}/api/token/refresh: 401, the personal access token was refused "
                             "(Token is invalid or expired)",
                "unreachable": "cannot reach Label Studio at http://127.0.0.1:",
                "not json": f"GET {fake.url}/api/projects?page=1&page_size=100&title=fleet+ratings: 502 Bad Gateway "
                            "(<html><body>Bad Gateway</body></html>)",
                "other config": f"project 'fleet ratings' (id 1) on {fake.url} has another labeling config",
                "no url": "--url: give Label Studio's address or set LABEL_STUDIO_URL",
                "storage": f"POST {fake.url}/api/storages/localfiles: 400 Bad Request (Absolute local path "
                           f'"{files[2].resolve()}" must be a subdirectory of LOCAL_FILES_DOCUMENT_ROOT='
                           '"/srv/label-studio" by security reasons.)'}[case] in err
        if case == "storage":  # the project made is kept: a push with a storage path inside the root finishes it
            assert fake.tasks[1] == [] and fake.storages == []
        elif case != "bad token":
            assert all(m == "GET" or p == "/api/token/refresh" for m, p in fake.calls())


def test_an_answer_that_is_not_json_is_one_line():
    with FakeLabelStudio() as fake:
        fake.broken = "/api/projects"
        ls = LabelStudio(fake.url, LEGACY)
        fake_answer = fake.answer

        def ok_html(method, path, query, body, auth):
            status, answer = fake_answer(method, path, query, body, auth)
            return (200, answer) if isinstance(answer, bytes) else (status, answer)

        fake.answer = ok_html
        with pytest.raises(LabelStudioError, match=r"^GET http://127\.0\.0\.1:\d+/api/projects: the answer is not "
                                                   r"JSON \(not valid JSON \(Expecting value at column 1\)\): <html>"):
            ls.call("GET", "/api/projects")


def test_tasks_files_that_cannot_be_pushed_name_the_task(files, tmp_path, capsys):
    tasks = json.loads(files[0].read_text())
    cases = {"dup": [tasks[0], tasks[1], tasks[0]], "nodata": [tasks[0], {"predictions": []}],
             "versions": [tasks[0], {**tasks[1], "predictions": [{**tasks[1]["predictions"][0], "model_version": "x"}]}],
             "object": {"tasks": tasks}}
    expected = {"dup": "task 3: the image 'e.png' is in two tasks".replace("e.png", tasks[0]["data"]["path"]),
                "nodata": "task 2: no 'data' object with an image 'path' or 'image'",
                "versions": "the predictions carry 2 model versions (cleanmap-m1, x)",
                "object": "not a JSON array of Label Studio tasks"}
    with FakeLabelStudio() as fake:
        for name, value in cases.items():
            bad = tmp_path / f"{name}.json"
            bad.write_text(json.dumps(value))
            argv = args(fake, files)
            argv[argv.index("--tasks") + 1] = str(bad)
            assert main(argv) == 2
            err = one_line_error(capsys)
            assert f"{bad}" in err and expected[name] in err, err
        assert fake.requests == []  # refused before any call


def test_wait_up_names_what_the_server_answered():
    with FakeLabelStudio() as fake:
        fake.broken = "/health"
        with pytest.raises(LabelStudioError, match=r"not up after 0\.1 s: GET .*/health: 502 Bad Gateway"):
            LabelStudio(fake.url, LEGACY).wait_up(0.1, poll_s=0.05)
        fake.broken = None
        LabelStudio(fake.url, LEGACY).wait_up(0.1, poll_s=0.05)
