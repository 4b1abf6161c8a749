"""Label Studio's REST API over the standard library's ``urllib`` (docs/annotation.md, "Pushing to
Label Studio"): the few calls ``cleanmap annotate push`` makes, each failure one line.

Authorisation takes either kind of token Label Studio (1.23) gives a user: a **personal access
token** (a JWT refresh token, ``Account & Settings > Personal Access Token``), exchanged at
``POST /api/token/refresh`` for a short-lived access token sent as ``Authorization: Bearer``
(exchanged again when it expires mid-push), or a **legacy token** (``Authorization: Token``,
the one ``label-studio start --user-token T`` gives the user it creates; the organisation must
have legacy tokens enabled, ``--enable-legacy-api-token``).

Every answer is read bounded (:data:`MAX_RESPONSE_BYTES`) and parsed by the package's JSON reader
(:func:`cleanmap_train.jsonl.parse_json`); an unreachable server, an HTTP error (its ``detail``
quoted), a timeout and an answer that is not JSON are a :class:`LabelStudioError` naming the
method and URL.
"""

from __future__ import annotations

import json
import re
import time
import urllib.error
import urllib.request
from urllib.parse import urlencode, urlsplit

from ..jsonl import JsonError, parse_json, quoted

#: The largest answer read from the server (a page of tasks with their data).
MAX_RESPONSE_BYTES = 64 * 2**20
TIMEOUT_S = 60.0
#: A JWT: three base64url parts (a personal access token is one; a legacy token is hex).
_JWT = re.compile(r"^eyJ[A-Za-z0-9_-]*\.[A-Za-z0-9_-]+\.[A-Za-z0-9_-]+$")


class LabelStudioError(RuntimeError):
    """A call to Label Studio failed; the message is one line naming the method and URL, ``status``
    the HTTP status of an error answer (None for no answer)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.status = status


def is_personal_access_token(token: str) -> bool:
    """True for a JWT (a personal access token), False for a legacy token."""
    return bool(_JWT.match(token))


def _detail(body: bytes) -> str:
    """What an error answer says: its ``detail`` / validation errors, else its first characters."""
    text = body.decode("utf-8", "replace")
    try:
        value = parse_json(text)
    except JsonError:
        return quoted(" ".join(text.split()), 200)
    if isinstance(value, dict):
        errors = value.get("validation_errors")
        if isinstance(errors, dict):  # {"field": ["message", ...]}: the messages, field named
            value = "; ".join(" ".join(map(str, v)) if k == "non_field_errors" else f"{k}: {' '.join(map(str, v))}"
                              for k, v in errors.items() if isinstance(v, list)) or errors
        else:
            value = value.get("detail") or value.get("message") or value
    return quoted(value if isinstance(value, str) else json.dumps(value, sort_keys=True), 300)


class LabelStudio:
    """One user's API access to the Label Studio at ``url`` with ``token`` (either kind)."""

    def __init__(self, url: str, token: str, *, timeout: float = TIMEOUT_S):
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise LabelStudioError(f"--url {url!r} is not an http:// or https:// address")
        token = token.strip()
        if not token:
            raise LabelStudioError("no API token: give --token or set LABEL_STUDIO_API_KEY")
        self.url, self.timeout, self._token = url.rstrip("/"), timeout, token
        self.personal = is_personal_access_token(token)
        self._authorisation: str | None = None

    def _send(self, method: str, path: str, body=None, authorise: bool = True):
        """The JSON answer (None when empty) of one call; :class:`LabelStudioError` otherwise."""
        where = f"{method} {self.url}{path}"
        headers = {"Accept": "application/json"}
        data = None
        if body is not None:
            data = json.dumps(body).encode("utf-8")
            headers["Content-Type"] = "application/json"
        if authorise:
            headers["Authorization"] = self.authorisation()
        request = urllib.request.Request(self.url + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as answer:  # noqa: S310 (http(s) only)
                raw = answer.read(MAX_RESPONSE_BYTES + 1)
        except urllib.error.HTTPError as e:
            detail = _detail(e.read(64 * 1024))
            if e.code == 401:
                kind = "personal access token" if self.personal else "legacy token"
                raise LabelStudioError(f"{where}: 401, the {kind} was refused ({detail})", 401) from None
            raise LabelStudioError(f"{where}: {e.code} {e.reason} ({detail})", e.code) from None
        except urllib.error.URLError as e:
            raise LabelStudioError(f"cannot reach Label Studio at {self.url} ({e.reason})") from None
        except TimeoutError:
            raise LabelStudioError(f"{where}: no answer within {self.timeout:g} s") from None
        except OSError as e:
            raise LabelStudioError(f"{where}: the connection failed ({e})") from None
        if len(raw) > MAX_RESPONSE_BYTES:
            raise LabelStudioError(f"{where}: the answer is larger than {MAX_RESPONSE_BYTES >> 20} MB")
        if not raw.strip():
            return None
        try:
            return parse_json(raw.decode("utf-8"))
        except (UnicodeDecodeError, JsonError) as e:
            detail = e.problem if isinstance(e, JsonError) else "not UTF-8"
            raise LabelStudioError(f"{where}: the answer is not JSON ({detail}): "
                                   f"{quoted(' '.join(raw[:200].decode('utf-8', 'replace').split()), 120)}") from None

    def authorisation(self) -> str:
        """The ``Authorization`` header: ``Token T``, or ``Bearer`` and an access token that the
        personal access token was exchanged for."""
        if self._authorisation is None:
            if not self.personal:
                self._authorisation = f"Token {self._token}"
            else:
                answer = self._send("POST", "/api/token/refresh", {"refresh": self._token}, authorise=False)
                access = answer.get("access") if isinstance(answer, dict) else None
                if not isinstance(access, str) or not access:
                    raise LabelStudioError(f"POST {self.url}/api/token/refresh: no access token in the answer")
                self._authorisation = f"Bearer {access}"
        return self._authorisation

    def call(self, method: str, path: str, body=None, **params):
        """One authorised call; an expired access token is exchanged again once."""
        if params:
            path = f"{path}?{urlencode(params)}"
        try:
            return self._send(method, path, body)
        except LabelStudioError as e:
            if not (self.personal and e.status == 401) or self._authorisation is None:
                raise
            self._authorisation = None  # the access token expired (minutes): exchange the refresh token again
            return self._send(method, path, body)

    def wait_up(self, seconds: float, poll_s: float = 2.0) -> None:
        """Wait until ``/health`` answers ``{"status": "UP"}`` (a server still starting)."""
        deadline = time.monotonic() + seconds
        while True:
            try:
                health = self._send("GET", "/health", authorise=False)
                if isinstance(health, dict) and health.get("status") == "UP":
                    return
                problem = f"/health answered {quoted(json.dumps(health), 120)}"
            except LabelStudioError as e:
                problem = str(e)
            if time.monotonic() + poll_s > deadline:
                raise LabelStudioError(f"Label Studio at {self.url} not up after {seconds:g} s: {problem}")
            time.sleep(poll_s)

    def pages(self, path: str, key: str, page_size: int = 100, **params) -> list[dict]:
        """Every item of a paginated list (``results`` / ``tasks`` of each page)."""
        items: list[dict] = []
        page = 1
        while True:
            answer = self.call("GET", path, page=page, page_size=page_size, **params)
            batch = answer.get(key) if isinstance(answer, dict) else answer if isinstance(answer, list) else None
            if not isinstance(batch, list):
                raise LabelStudioError(f"GET {self.url}{path}: the answer has no {key!r} list")
            items.extend(x for x in batch if isinstance(x, dict))
            if not batch or isinstance(answer, list):
                last = True
            elif isinstance(answer.get("total"), int):  # the task list: a total, no link to the next page
                last = len(items) >= answer["total"]
            elif "next" in answer:  # the project list: a link to the next page
                last = not answer["next"]
            else:
                last = len(batch) < page_size
            if last:
                return items
            page += 1
