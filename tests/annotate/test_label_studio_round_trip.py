"""The round trip with a real Label Studio (``make test-annotate``): ``cleanmap annotate push``
makes a project with the generated config and the tasks with the scorer's predictions (again:
nothing added), ratings submitted through the API by two raters,
exported in both forms, imported back, a second import adding nothing, and ``cleanmap eval
alignment`` scoring one rater's ratings. Skipped unless ``CLEANMAP_LABEL_STUDIO`` names a
``label-studio`` executable (it starts a server: about a minute)."""

import json
import re

import pytest

from cleanmap_train.annotate.config import labeling_config
from cleanmap_train.cli import main

from .helpers import clear_day, make_images, result, score_row, write_jsonl
from .label_studio import Client, Server, executable

pytestmark = pytest.mark.skipif(
    executable() is None, reason="Label Studio is not installed here, or CLEANMAP_LABEL_STUDIO does not name its "
                                 "label-studio: `make test-annotate` installs it into .venv-label-studio/ and runs this")

LEGACY_TOKEN = "cleanmap-round-trip-token"
IMAGES = ["road/a.png", "road/b.png", "road/c.png", "d.png"]
#: What each rater submits per image (on the prompts' scales), None: the rater skips the task.
ALICE = {"road/a.png": {"blur_day": 1, "illumination": 2, "degradation": 7, "occlusion": 0, "visibility": 8,
                        "lane_clarity": "clear", "description": "dry road, paint a little worn"},
         "road/b.png": {"blur_day": 6, "illumination": 5, "degradation": 2, "occlusion": 3, "visibility": 2,
                        "lane_clarity": "unclear", "description": "blurred, faded lines"},
         "road/c.png": None}
BOB = {"road/a.png": {"blur_day": 2, "illumination": 2, "degradation": 6, "occlusion": 1, "visibility": 7,
                      "lane_clarity": "clear", "description": "clear day"},
       "road/b.png": {"blur_day": 7, "illumination": 4, "degradation": 3, "occlusion": 3, "visibility": 3,
                      "lane_clarity": "unclear", "description": "motion blur"},
       "road/c.png": {"blur_day": 0, "illumination": 9, "degradation": 5, "occlusion": 0, "visibility": 5,
                      "lane_clarity": "unclear", "description": "glare"}}


def stored(answers: dict) -> dict:
    out = {k: v for k, v in answers.items() if k not in ("lane_clarity", "description")}
    out["degradation"] = 10 - out["degradation"]
    return out


def test_label_studio_round_trip(tmp_path, capsys):
    def show(text: str) -> None:  # the commands' output, shown by `make test-annotate` (pytest -s)
        with capsys.disabled():
            print(text, end="" if text.endswith("\n") else "\n")

    images = tmp_path / "images"
    make_images(images, IMAGES)
    scores = write_jsonl(tmp_path / "scores.jsonl", [
        score_row("road/a.png", clear_day(), mass=0.9, c_l=0.9, gcs=7.2, dpcs=6.8),
        score_row("road/b.png", clear_day(blur=5, degradation=8, visibility=3), mass=0.5, c_l=0.2, gcs=1.4, dpcs=0.9),
        score_row("road/c.png", clear_day(illumination=8, visibility=5), mass=0.7, c_l=0.4, gcs=3.1, dpcs=2.5),
        score_row("d.png", clear_day(), mass=0.95, c_l=0.95, gcs=7.2, dpcs=6.8)])
    tasks_file = tmp_path / "tasks.json"
    assert main(["annotate", "tasks", "--scores", str(scores), "--images", str(images), "--out", str(tasks_file),
                 "--document-root", str(tmp_path), "--model-version", "cleanmap-test"]) == 0
    tasks = json.loads(tasks_file.read_text())

    server = Server(executable(), tmp_path / "ls", tmp_path, ("alice@example.com", "alice-pass-1234"), LEGACY_TOKEN)
    try:
        show(f"label studio up after {server.wait_up():.0f} s on port {server.port}")
        alice = Client(server.url, "alice@example.com", "alice-pass-1234")
        push = ["annotate", "push", "--url", server.url, "--tasks", str(tasks_file), "--factors", "clear_day",
                "--title", "cleanmap ratings", "--local-files-root", str(images)]
        capsys.readouterr()
        assert main([*push, "--token", alice.personal_access_token]) == 0
        pushed = capsys.readouterr().out
        show(pushed)
        assert "created with the labeling config" in pushed and "local-files storage" in pushed
        assert "4 task(s) imported with 4 prediction(s); 0 already in the project" in pushed
        # Label Studio 1.23 takes the first imported predictions' version itself; push sets it otherwise
        assert re.search(r"model version for prelabelling: cleanmap-test \((already )?set\)", pushed)
        pid = int(re.search(r"\(id (\d+)\)", pushed).group(1))
        assert main([*push, "--token", LEGACY_TOKEN]) == 0  # again, with the token `label-studio start` gave
        again = capsys.readouterr().out
        show(again)
        assert "already there, same labeling config" in again and ": already there" in again
        assert "0 task(s) imported with 0 prediction(s); 4 already in the project" in again
        assert "cleanmap-test (already set)" in again and "nothing changed" in again
        project = alice.get(f"/api/projects/{pid}")
        assert (project["title"], project["task_number"], project["model_version"], project["show_collab_predictions"]) == (
            "cleanmap ratings", 4, "cleanmap-test", True)
        assert project["label_config"] == labeling_config("clear_day").strip()  # kept, its last newline dropped
        storages = alice.get("/api/storages/localfiles", project=pid)
        assert [s["path"] for s in storages] == [str(images)]
        invite = alice.get("/api/invite")["invite_url"]
        bob = Client(server.url, "bob@example.com", "bob-pass-12345", invite=invite)
        assert bob.user["id"] != alice.user["id"]
        assert {p["id"] for p in bob.get("/api/projects")["results"]} == {pid}
        predictions = alice.get("/api/predictions", project=pid)
        assert sorted((p["model_version"], p["score"]) for p in predictions) == sorted(
            ("cleanmap-test", t["predictions"][0]["score"]) for t in tasks)
        listed = alice.get("/api/tasks", project=pid, page_size=100)["tasks"]
        by_path = {t["data"]["path"]: t for t in listed}
        image = alice.raw(by_path["road/a.png"]["data"]["image"])
        assert image.status_code == 200 and image.content == (images / "road/a.png").read_bytes()
        for who, ratings in ((alice, ALICE), (bob, BOB)):
            for path, answers in ratings.items():
                body = ({"result": [], "was_cancelled": True} if answers is None
                        else {"result": result(answers), "lead_time": 3.0})
                who.post(f"/api/tasks/{by_path[path]['id']}/annotations", body)
        exports = {}
        for form in ("JSON", "JSON_MIN"):
            r = alice.raw(f"/api/projects/{pid}/export?exportType={form}&download_all_tasks=true")
            assert r.status_code == 200, r.text[:300]
            exports[form] = tmp_path / f"export-{form.lower()}.json"
            exports[form].write_bytes(r.content)
    finally:
        server.stop()

    out = tmp_path / "ratings"
    args = ["annotate", "import", str(exports["JSON"]), "--images-root", str(images), "--out", str(out)]
    capsys.readouterr()
    assert main(args) == 0
    first = capsys.readouterr().out
    show(first)
    assert "4 task(s), 5 submitted rating(s); left out: 1 cancelled (skipped), 1 task(s) unrated" in first
    assert "5 added, 0 updated, 0 unchanged" in first
    a, b = str(alice.user["id"]), str(bob.user["id"])
    rows = {r["id"]: r for r in map(json.loads, (out / "ratings.jsonl").read_text().splitlines())}
    expected = {f"{p}#{rater}": {"id": f"{p}#{rater}", "image": p, **stored(ans), "description": ans["description"],
                                 "source": f"label-studio:{rater}"}
                for rater, ratings in ((a, ALICE), (b, BOB)) for p, ans in ratings.items() if ans is not None}
    assert rows == expected
    prov = {p["id"]: p for p in map(json.loads, (out / "provenance.jsonl").read_text().splitlines())}
    assert {k: p["lane_clarity"] for k, p in prov.items()} == {
        f"{p}#{rater}": ans["lane_clarity"] for rater, ratings in ((a, ALICE), (b, BOB))
        for p, ans in ratings.items() if ans is not None}
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main(args) == 0
    again = capsys.readouterr().out
    show(again)
    assert "0 added, 0 updated, 5 unchanged" in again
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert main(["annotate", "import", str(exports["JSON_MIN"]), "--images-root", str(images),
                 "--out", str(tmp_path / "ratings-min")]) == 0
    show(capsys.readouterr().out)
    assert (tmp_path / "ratings-min/ratings.jsonl").read_text() == (out / "ratings.jsonl").read_text()
    agreement = json.loads((out / "agreement.json").read_text())
    assert agreement["images_with_two_or_more_raters"] == 2 and agreement["factors"]["visibility"]["images_paired"] == 2
    # the ratings are a dataset `eval alignment` scores and `data import` reads
    report = tmp_path / "alignment"
    assert main(["eval", "alignment", "--pred", str(scores), "--human", str(out / "raters" / f"{b}.jsonl"),
                 "--out", str(report), "--data-description", "round-trip test images", "--no-plots",
                 "--factor-set", "clear_day", "--bootstrap-resamples", "200"]) == 0
    show(capsys.readouterr().out)
    aligned = json.loads((report / "report.json").read_text())
    assert aligned["n"] == 3 and aligned["n_unmatched"] == 1
    # bob's ratings order the three images as the scorer does: a (best), c, b (worst)
    assert aligned["gcs"]["srcc"] == pytest.approx(1.0)
    assert main(["data", "import", "--annotations", str(out / "ratings.jsonl"), "--images-root", str(images),
                 "--out", str(tmp_path / "dataset")]) == 0
    show(capsys.readouterr().out)
