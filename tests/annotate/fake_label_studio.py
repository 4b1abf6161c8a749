"""A tiny stand-in for Label Studio's REST API (http.server in a thread) for the push tests: the
calls ``cleanmap annotate push`` makes, answered as Label Studio 1.23 answers them (paginated
lists, a model version accepted only when a prediction carries it, a 401 for a wrong token),
every request recorded for the tests to check."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

PAT = "eyJhbGciOiJIUzI1NiJ9.eyJ0b2tlbl90eXBlIjoicmVmcmVzaCJ9.c2lnbmF0dXJl"
LEGACY = "0123456789abcdef0123456789abcdef01234567"


class FakeLabelStudio:
    def __init__(self, *, legacy_enabled: bool = True, page_size_max: int = 3):
        self.legacy_enabled, self.page_size_max = legacy_enabled, page_size_max
        self.requests: list[tuple[str, str, str | None, object]] = []  # (method, path, Authorization, body)
        self.projects: dict[int, dict] = {}
        self.tasks: dict[int, list[dict]] = {}
        self.storages: list[dict] = []
        self.accesses = 0
        self.expired: set[str] = set()  # access tokens answered 401, as an expired one is
        self.broken: str | None = None  # a path answered with an HTML page instead of JSON
        self.document_root: str | None = None  # LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT: storages only inside it
        self.lock = threading.Lock()
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def _serve(self, method):
                parts = urlsplit(self.path)
                length = int(self.headers.get("Content-Length") or 0)
                body = json.loads(self.rfile.read(length)) if length else None
                query = {k: v[0] for k, v in parse_qs(parts.query).items()}
                with fake.lock:
                    fake.requests.append((method, parts.path, self.headers.get("Authorization"), body))
                    status, answer = fake.answer(method, parts.path, query, body, self.headers.get("Authorization"))
                raw = answer if isinstance(answer, bytes) else json.dumps(answer).encode()
                self.send_response(status)
                self.send_header("Content-Type", "text/html" if isinstance(answer, bytes) else "application/json")
                self.send_header("Content-Length", str(len(raw)))
                self.end_headers()
                self.wfile.write(raw)

            def do_GET(self):
                self._serve("GET")

            def do_POST(self):
                self._serve("POST")

            def do_PATCH(self):
                self._serve("PATCH")

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()

    def calls(self, method: str | None = None) -> list[tuple[str, str]]:
        return [(m, p) for m, p, _, _ in self.requests if method is None or m == method]

    def add_project(self, title: str, label_config: str, tasks=()) -> int:
        pid = len(self.projects) + 1
        self.projects[pid] = {"id": pid, "title": title, "label_config": label_config, "model_version": "",
                              "show_collab_predictions": True}
        self.tasks[pid] = [dict(t, id=100 * pid + n) for n, t in enumerate(tasks)]
        return pid

    def _authorised(self, header: str | None) -> bool:
        if header == f"Token {LEGACY}":
            return self.legacy_enabled
        return bool(header) and header.startswith("Bearer access-") and header[7:] not in self.expired

    def _page(self, items: list, query: dict, key: str) -> tuple[int, dict]:
        page, size = int(query.get("page", 1)), min(int(query.get("page_size", 100)), self.page_size_max)
        chunk = items[(page - 1) * size: page * size]
        if page > 1 and not chunk:
            return 404, {"detail": "Invalid page."}
        more = page * size < len(items)
        if key == "tasks":
            return 200, {"tasks": chunk, "total": len(items), "total_annotations": 0, "total_predictions": 0}
        return 200, {"count": len(items), "next": f"?page={page + 1}" if more else None, "previous": None,
                     "results": chunk}

    def answer(self, method, path, query, body, auth):
        if self.broken == path:
            return 502, b"<html><body>Bad Gateway</body></html>"
        if path == "/health":
            return 200, {"status": "UP"}
        if path == "/api/token/refresh" and method == "POST":
            if body != {"refresh": PAT}:
                return 401, {"detail": "Token is invalid or expired", "code": "token_not_valid"}
            self.accesses += 1
            return 200, {"access": f"access-{self.accesses}"}
        if not self._authorised(auth):
            detail = ("Authentication token no longer valid: legacy token authentication has been disabled "
                      "for this organization" if auth and auth.startswith("Token") else "Token is invalid or expired")
            return 401, {"detail": detail}
        if path == "/api/projects" and method == "GET":
            found = [p for p in self.projects.values() if query.get("title", "").lower() in p["title"].lower()]
            return self._page(found, query, "results")
        if path == "/api/projects" and method == "POST":
            pid = self.add_project(body["title"], body["label_config"])
            return 201, self.projects[pid]
        if path.startswith("/api/projects/"):
            parts = path.split("/")
            pid = int(parts[3])
            if pid not in self.projects:
                return 404, {"detail": "Not found."}
            if len(parts) == 5 and parts[4] == "import" and method == "POST":
                start = len(self.tasks[pid])
                self.tasks[pid] += [dict(t, id=100 * pid + start + n) for n, t in enumerate(body)]
                return 201, {"task_count": len(body), "annotation_count": 0,
                             "prediction_count": sum(len(t.get("predictions", [])) for t in body)}
            if method == "GET":
                return 200, self.projects[pid]
            if method == "PATCH":
                version = body.get("model_version")
                carried = {p["model_version"] for t in self.tasks[pid] for p in t.get("predictions", [])}
                if version and version not in carried:
                    return 400, {"validation_errors": {"model_version": [
                        "Model version doesn't exist either as live model or as static predictions."]}}
                self.projects[pid].update(body)
                return 200, self.projects[pid]
        if path == "/api/storages/localfiles":
            if method == "GET":
                return 200, [s for s in self.storages if s["project"] == int(query["project"])]
            if self.document_root and not body["path"].startswith(self.document_root + "/"):
                return 400, {"status_code": 400, "detail": "Validation error", "validation_errors": {"non_field_errors": [
                    f'Absolute local path "{body["path"]}" must be a subdirectory of LOCAL_FILES_DOCUMENT_ROOT='
                    f'"{self.document_root}" by security reasons.']}}
            storage = dict(body, id=len(self.storages) + 1, type="localfiles")
            self.storages.append(storage)
            return 201, storage
        if path == "/api/tasks" and method == "GET":
            listed = [{"id": t["id"], "data": t["data"]} for t in self.tasks[int(query["project"])]]
            return self._page(listed, query, "tasks")
        return 404, {"detail": "Not found."}
