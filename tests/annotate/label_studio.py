"""A real Label Studio for the round-trip test: started on a free port with a temporary data dir,
driven through its HTTP API as two raters (personal access tokens: a session login creates a
refresh token, exchanged for an access token at ``/api/token/refresh``). The user it starts with
also has a legacy token (``LABEL_STUDIO_USER_TOKEN``, legacy tokens enabled), as
docs/annotation.md starts it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import requests

#: Where ``make test-annotate`` installs Label Studio (its own virtualenv).
DEFAULT_EXECUTABLE = Path(__file__).resolve().parents[2] / ".venv-label-studio" / "bin" / "label-studio"
START_TIMEOUT_S = 600  # 97 s alone on 2 cores, 194 s beside other jobs


def executable() -> Path | None:
    """The ``label-studio`` to run: ``CLEANMAP_LABEL_STUDIO``, set by ``make test-annotate``."""
    named = os.environ.get("CLEANMAP_LABEL_STUDIO")
    return Path(named) if named and Path(named).is_file() else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``label-studio start`` in its own process group, stopped (that group only) on exit."""

    def __init__(self, exe: Path, data_dir: Path, document_root: Path, owner: tuple[str, str], legacy_token: str):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = data_dir / "label-studio.log"
        data_dir.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "LABEL_STUDIO_USERNAME": owner[0], "LABEL_STUDIO_PASSWORD": owner[1],
               "LABEL_STUDIO_USER_TOKEN": legacy_token, "LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN": "true",
               "LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED": "true",
               "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT": str(document_root),
               "LABEL_STUDIO_DISABLE_SIGNUP_WITHOUT_LINK": "true", "SENTRY_DSN": "", "FRONTEND_SENTRY_DSN": ""}
        with self.log.open("wb") as log:
            self.process = subprocess.Popen(
                [str(exe), "start", "--no-browser", "--host", "127.0.0.1", "--port", str(self.port),
                 "--data-dir", str(data_dir / "data")], env=env, stdout=log, stderr=subprocess.STDOUT,
                cwd=data_dir, start_new_session=True)

    def wait_up(self) -> float:
        start = time.monotonic()
        while time.monotonic() - start < START_TIMEOUT_S:
            if self.process.poll() is not None:
                raise RuntimeError(f"label-studio exited ({self.process.returncode}): {self.log.read_text()[-2000:]}")
            try:
                if requests.get(self.url + "/health", timeout=5).json().get("status") == "UP":
                    return time.monotonic() - start
            except (requests.RequestException, ValueError):
                pass
            time.sleep(2)
        raise RuntimeError(f"label-studio not up after {START_TIMEOUT_S} s: {self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()


class Client:
    """One user's API access (Bearer access token)."""

    def __init__(self, url: str, email: str, password: str, *, invite: str | None = None):
        self.url = url
        page = invite or "/user/login/"
        s = requests.Session()
        s.get(url + page, timeout=30)
        r = s.post(url + page, data={"email": email, "password": password,
                                     "csrfmiddlewaretoken": s.cookies.get("csrftoken")},
                   headers={"Referer": url + page}, allow_redirects=False, timeout=30)
        assert r.status_code == 302, f"{page}: {r.status_code} {r.text[:300]}"
        r = s.post(url + "/api/token/", headers={"X-CSRFToken": s.cookies.get("csrftoken"), "Referer": url},
                   timeout=30)
        assert r.status_code == 201, r.text[:300]
        self.personal_access_token = r.json()["token"]
        access = requests.post(url + "/api/token/refresh", json={"refresh": self.personal_access_token}, timeout=30)
        self.headers = {"Authorization": f"Bearer {access.json()['access']}"}
        self.user = self.get("/api/current-user/whoami")

    def _check(self, r: requests.Response):
        assert r.status_code < 300, f"{r.request.method} {r.url}: {r.status_code} {r.text[:500]}"
        return r.json() if r.content else None

    def get(self, path: str, **params):
        return self._check(requests.get(self.url + path, headers=self.headers, params=params, timeout=60))

    def post(self, path: str, body):
        return self._check(requests.post(self.url + path, headers=self.headers, json=body, timeout=60))

    def raw(self, path: str) -> requests.Response:
        return requests.get(self.url + path, headers=self.headers, timeout=60)
