"""A Label Studio project filled with ``cleanmap annotate tasks`` output, through its REST API
(docs/annotation.md, "Pushing to Label Studio"; the client is :mod:`.label_studio`).

:func:`push` makes the project ready for raters, each step done only when the project lacks it,
so pushing again adds nothing:

1. the project titled ``title`` (exactly), created with the labeling config (:mod:`.config`) when
   there is none; one holding another config is refused (a project's questions are its config);
2. a local-files source storage for ``local_files_root`` (Label Studio serves only the folders a
   storage names), unless one with that path is there; not synced: the tasks name their images;
3. the tasks not yet in the project, each with its prediction, imported in batches; a task is
   known by its ``data.path`` (``data.image`` when it has none);
4. the project's model version (``Settings > Annotation > Use predictions to prelabel tasks``) set
   to the one the tasks' predictions carry, so raters open each task with the scorer's answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..jsonl import JsonlError, read_json
from ..paths import read_regular_text
from .label_studio import LabelStudio, LabelStudioError

#: Tasks per import call (Label Studio reads each call's body in memory).
IMPORT_BATCH = 500
#: The largest labeling config read.
MAX_CONFIG_BYTES = 2**20


class PushError(ValueError):
    """The tasks or config cannot be pushed, or the project refuses them; one line."""


@dataclass(frozen=True)
class PushReport:
    """What :func:`push` found and did."""

    project_id: int
    project_created: bool
    storage: str | None  # "added", "already there" or None (no local-files root given)
    imported: int
    predictions: int
    already_there: int
    model_version: str | None
    model_version_set: bool

    @property
    def changed(self) -> bool:
        return self.project_created or self.storage == "added" or self.imported > 0 or self.model_version_set


def task_key(task: dict) -> str | None:
    data = task.get("data") if isinstance(task, dict) else None
    if not isinstance(data, dict):
        return None
    key = data.get("path", data.get("image"))
    return key if isinstance(key, str) and key else None


def read_tasks(path: str | Path) -> tuple[list[dict], str | None]:
    """The tasks of a tasks file and the one model version their predictions carry (None when
    they carry none); :class:`PushError` names the file and the task that is not one."""
    try:
        tasks = read_json(path)
    except JsonlError as e:
        raise PushError(str(e)) from None
    if not isinstance(tasks, list) or not tasks:
        raise PushError(f"{path}: not a JSON array of Label Studio tasks (write it with `cleanmap annotate tasks`)")
    versions, seen = set(), set()
    for n, task in enumerate(tasks, 1):
        key = task_key(task)
        if key is None:
            raise PushError(f"{path} task {n}: no 'data' object with an image 'path' or 'image'")
        if key in seen:
            raise PushError(f"{path} task {n}: the image {key!r} is in two tasks")
        seen.add(key)
        predictions = task.get("predictions", [])
        if not isinstance(predictions, list) or not all(isinstance(p, dict) for p in predictions):
            raise PushError(f"{path} task {n}: 'predictions' is not a list of objects")
        for p in predictions:
            version = p.get("model_version")
            if not isinstance(version, str) or not version:
                raise PushError(f"{path} task {n}: a prediction without a 'model_version'")
            versions.add(version)
    if len(versions) > 1:
        shown = ", ".join(sorted(versions)[:3])
        raise PushError(f"{path}: the predictions carry {len(versions)} model versions ({shown}); a project "
                        "prelabels with one: push each version's tasks to its own project")
    return tasks, next(iter(versions), None)


def read_config(path: str | Path) -> str:
    try:
        text = read_regular_text(path, what="labeling config", max_bytes=MAX_CONFIG_BYTES)
    except FileNotFoundError:
        raise PushError(f"{path}: no such labeling config") from None
    except UnicodeDecodeError:
        raise PushError(f"{path}: the labeling config is not UTF-8 text") from None
    except OSError as e:
        raise PushError(str(e) if str(path) in str(e) else f"{path}: cannot read the labeling config ({e})") from None
    if "<View" not in text:
        raise PushError(f"{path}: not a Label Studio labeling config (no <View> root; write it with "
                        "`cleanmap annotate config`)")
    return text


def find_project(ls: LabelStudio, title: str) -> dict | None:
    """The project titled exactly ``title`` (Label Studio's filter matches substrings)."""
    same = [p for p in ls.pages("/api/projects", "results", title=title) if p.get("title") == title]
    if len(same) > 1:
        raise PushError(f"{ls.url}: {len(same)} projects are titled {title!r} (ids "
                        f"{', '.join(str(p.get('id')) for p in same)}); give a title only one has")
    return same[0] if same else None


def _same_config(a: str, b: str) -> bool:
    return " ".join(a.split()) == " ".join(b.split())


def push(ls: LabelStudio, tasks: list[dict], model_version: str | None, config: str, title: str, *,
         local_files_root: str | Path | None = None, batch: int | None = None) -> PushReport:
    """Fill the project ``title`` on ``ls`` with ``tasks`` (steps in the module's docstring)."""
    project = find_project(ls, title)
    created = project is None
    if created:
        project = ls.call("POST", "/api/projects", {"title": title, "label_config": config})
        if not isinstance(project, dict) or not isinstance(project.get("id"), int):
            raise LabelStudioError(f"POST {ls.url}/api/projects: the answer has no project id")
    elif not _same_config(str(project.get("label_config", "")), config):
        raise PushError(f"project {title!r} (id {project['id']}) on {ls.url} has another labeling config; give "
                        "another --title (a project's questions are its config)")
    pid = project["id"]

    storage = None
    if local_files_root is not None:
        root = str(Path(local_files_root).expanduser().resolve())
        storages = ls.call("GET", "/api/storages/localfiles", project=pid) or []
        if any(isinstance(s, dict) and s.get("path") == root for s in storages):
            storage = "already there"
        else:
            ls.call("POST", "/api/storages/localfiles", {"project": pid, "path": root, "title": Path(root).name,
                                                         "use_blob_urls": False})
            storage = "added"

    there = set() if created else {task_key(t) for t in ls.pages("/api/tasks", "tasks", page_size=500, project=pid)}
    new = [t for t in tasks if task_key(t) not in there]
    batch = batch or IMPORT_BATCH
    imported = predictions = 0
    for start in range(0, len(new), batch):
        part = new[start:start + batch]
        answer = ls.call("POST", f"/api/projects/{pid}/import", part)
        count = answer.get("task_count") if isinstance(answer, dict) else None
        if count != len(part):
            raise LabelStudioError(f"POST {ls.url}/api/projects/{pid}/import: {count!r} task(s) imported of "
                                   f"{len(part)} ({imported} before); push again to import the rest")
        imported += count
        predictions += int(answer.get("prediction_count") or 0)

    version_set = False
    if model_version is not None:
        current = ls.call("GET", f"/api/projects/{pid}")
        if not (isinstance(current, dict) and current.get("model_version") == model_version
                and current.get("show_collab_predictions")):
            ls.call("PATCH", f"/api/projects/{pid}", {"model_version": model_version, "show_collab_predictions": True})
            version_set = True
    return PushReport(pid, created, storage, imported, predictions, len(tasks) - len(new), model_version, version_set)
