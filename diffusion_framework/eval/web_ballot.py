"""ballot=web: every evaluator votes on their own phone, independently and at once.

``WebBallot`` serves one static page (``web_page.html``, vanilla JS) and a small JSON API from a
``ThreadingHTTPServer`` in a background thread. Each evaluator has a link with their own random
token (kept in ``<eval dir>/ballot_tokens.json``, so a re-run gives the same links), printed with
its QR code when segno (extra ``web``) is installed. The page polls ``GET /api/state`` and shows
the open trial by case and trial number only (the checkpoint stays hidden), the evaluator's own
vote and nothing of the others'. ``POST /api/vote`` stores the vote at once in the ``VoteStore``
from the request's thread; a vote may be changed until every evaluator has voted, which closes the
trial and lets the sweep go on. Requests that are not valid change nothing and get a 4xx JSON error.

Routes (the token is always the ``token`` query parameter):
- ``GET /``: the page.
- ``GET /api/state``: ``{"evaluator", "state": "waiting" | "open", "trial_closed", "poll_s", ...}``;
  when open also ``"trial": {"ref", "case", "trial"}``, ``"your_vote"`` and the trial's ``"videos"``.
- ``POST /api/vote``: body ``{"trial": <ref>, "vote": "success" | "failure"}``.
- ``GET /video/<camera>.mp4``: the open trial's recording (sim, ``show_video``), with byte ranges.

Serving phones on the network (``ballot.host=0.0.0.0``) means serving anyone there: a request must
arrive within ``REQUEST_TIMEOUT_S``, at most ``MAX_CONNECTIONS`` are served at once (the oldest still
arriving gives way to a new one), bodies and votes of any other shape get a 400, a client going away
is one debug line, only the record dir's own files are served and the logs never show a token.
"""
from __future__ import annotations

import json
import logging
import os
import re
import secrets
import socket
import sys
import threading
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any, Mapping, Sequence, TextIO
from urllib.parse import parse_qs, quote, urlsplit

from diffusion_framework.common.atomic import is_temporary, write_json_atomically
from diffusion_framework.common.optional import install_command, optional
from diffusion_framework.eval.ballot import TrialForVote, WebBallotConfig
from diffusion_framework.eval.votes import VoteStore, VoteStoreError

log = logging.getLogger(__name__)

TOKENS_FILE = "ballot_tokens.json"
CHOICES = {"success": True, "failure": False}
MAX_BODY_BYTES = 4096
MAX_CONNECTIONS = 32          # served at once; a phone's page makes one request at a time
REQUEST_TIMEOUT_S = 5.0       # for a request to arrive, and for each part of the answer to be taken
VIDEO_CHUNK_BYTES = 1 << 16   # a video is sent in parts, each within REQUEST_TIMEOUT_S
ANY_ADDRESS = {"", "0.0.0.0"}
_VIDEO_PATH = re.compile(r"^/video/([A-Za-z0-9_.-]+\.mp4)$")
_RANGE = re.compile(r"^bytes=([0-9]{0,18})-([0-9]{0,18})$")
_DECIMAL = re.compile(r"[0-9]+")  # ASCII digits only (str.isdigit also takes "²")
_QUERY = re.compile(r"\?[^\s'\"]*")  # a URL's query string in a log line: where the token is
_BUSY = json.dumps({"error": "the ballot is busy; try again"}).encode()
_TURNED_AWAY = (b"HTTP/1.0 503 Service Unavailable\r\nContent-Type: application/json\r\nRetry-After: 1\r\n"
                b"Content-Length: %d\r\n\r\n%s" % (len(_BUSY), _BUSY))


class BallotRequestError(Exception):
    """A request the ballot refuses: answered with `status` and a short JSON error; nothing is stored."""

    def __init__(self, status: HTTPStatus, message: str, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.headers = status, message, dict(headers or {})


class BallotClosedError(RuntimeError):
    """The web ballot stopped while a trial was open for votes."""


def evaluator_tokens(eval_dir: str, evaluators: Sequence[str]) -> dict[str, str]:
    """{evaluator: token} from ``<eval_dir>/ballot_tokens.json``; evaluators without one get a new
    random token, written back (readable by the owner only) before it is handed out."""
    path = os.path.join(eval_dir, TOKENS_FILE)
    stored: dict[str, str] = {}
    if os.path.exists(path):
        with open(path) as f:
            stored = json.load(f)
        if not isinstance(stored, dict) or not all(isinstance(v, str) and v for v in stored.values()):
            raise ValueError(f"{path}: expected a JSON object {{evaluator: token}}, got {stored!r}; "
                             "delete it to issue new links")
    missing = [e for e in evaluators if e not in stored]
    if missing:
        stored.update({e: secrets.token_urlsafe(16) for e in missing})
        write_json_atomically(path, stored, private=True, indent=1, sort_keys=True)
    return {e: stored[e] for e in evaluators}


def lan_address() -> str:
    """This machine's address on its network (the one a UDP socket towards it would use; no packet is
    sent), else its host name."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("10.255.255.255", 1))
            return probe.getsockname()[0]
        except OSError:
            return socket.gethostname()


@dataclass(frozen=True)
class OpenTrial:
    """The trial open for votes: what the sweep asked about, its attempt and an opaque reference the
    page votes by (random, so it says nothing about the checkpoint)."""

    trial: TrialForVote
    attempt: int
    ref: str


def trial_videos(trial: TrialForVote) -> list[str]:
    """The finished mp4 files (one per camera) recorded for the trial: regular files of its record dir
    (a link to a file elsewhere, a folder or a pipe named *.mp4 is none)."""
    if not trial.record_dir or not os.path.isdir(trial.record_dir):
        return []
    return sorted(n for n in os.listdir(trial.record_dir) if n.endswith(".mp4") and not is_temporary(n)
                  and _file_inside(trial.record_dir, n))


def _file_inside(folder: str, name: str) -> bool:
    """Whether `name` in `folder`, all links resolved, is a regular file directly in `folder`."""
    path = os.path.realpath(os.path.join(folder, name))
    return os.path.dirname(path) == os.path.realpath(folder) and os.path.isfile(path)


def redact(line: str) -> str:
    """`line` with the query string of any URL in it (the token) replaced by ``?***``."""
    return _QUERY.sub("?***", line)


def parse_vote(body: bytes) -> tuple[str, str]:
    """(trial ref, choice) of a vote's body ``{"trial": <ref>, "vote": "success" | "failure"}``; any other
    body is a 400 naming what is wrong."""
    try:
        request = json.loads(body)
    except RecursionError as err:
        raise BallotRequestError(HTTPStatus.BAD_REQUEST, "the body is nested too deeply to be a vote") from err
    except ValueError as err:  # not UTF-8, not JSON
        raise BallotRequestError(HTTPStatus.BAD_REQUEST, f"the body is not JSON ({err})") from err
    if not isinstance(request, dict) or set(request) != {"trial", "vote"}:
        raise BallotRequestError(HTTPStatus.BAD_REQUEST, 'expected {"trial": <ref>, "vote": "success" | "failure"}, '
                                                         f"got {_shown(request)}")
    ref, choice = request["trial"], request["vote"]
    if not isinstance(ref, str):
        raise BallotRequestError(HTTPStatus.BAD_REQUEST,
                                 f"trial must be a string (the open trial's ref), got {_shown(ref)}")
    if not isinstance(choice, str) or choice not in CHOICES:
        raise BallotRequestError(HTTPStatus.BAD_REQUEST, f"vote must be one of {sorted(CHOICES)}, got {_shown(choice)}")
    return ref, choice


def _shown(value: Any, limit: int = 80) -> str:
    """`value`'s repr for an error message, cut to `limit` characters (its type where too deep for a repr)."""
    try:
        text = repr(value)
    except RecursionError:
        return f"a {type(value).__name__} nested too deeply"
    return text if len(text) <= limit else text[:limit] + "…"


class WebBallot:
    """The panel votes on their phones; see the module docstring for the page and its API."""

    name = "web"

    def __init__(self, evaluators: Sequence[str], *, host: str, port: int, link_host: str | None,
                 poll_interval_s: float, show_video: bool, out: TextIO | None = None) -> None:
        WebBallotConfig(host=host, port=port, link_host=link_host, poll_interval_s=poll_interval_s,
                        show_video=show_video)  # checks the settings
        self.evaluators = list(evaluators)
        self.host, self.port, self.link_host = str(host), int(port), link_host
        self.poll_interval_s, self.show_video = float(poll_interval_s), bool(show_video)
        self.out = out or sys.stdout
        self._changed = threading.Condition()  # guards everything below; notified on every vote
        self._store: VoteStore | None = None
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self._tokens: dict[str, str] = {}
        self._open: OpenTrial | None = None
        self._closed_refs: set[str] = set()
        self.page = resources.files("diffusion_framework.eval").joinpath("web_page.html").read_bytes()

    # -- lifecycle (PanelBallot) -------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the server listens on (the port chosen when configured as 0)."""
        if self._server is None:
            raise RuntimeError("WebBallot: not serving; open it first (ballot_session)")
        return self._server.server_address[:2]

    @property
    def links(self) -> dict[str, str]:
        """{evaluator: the link to their page}."""
        host, port = self.address
        shown = self.link_host or (lan_address() if host in ANY_ADDRESS else host)
        return {e: f"http://{shown}:{port}/?token={quote(t)}" for e, t in self._tokens.items()}

    def open(self, store: VoteStore) -> None:
        """Serve the pages for an evaluation into `store` (tokens kept beside it) and print the links."""
        if self._server is not None:
            raise RuntimeError(f"WebBallot: already serving on {self.address}")
        if list(store.evaluators) != self.evaluators:
            raise ValueError(f"WebBallot: the store's evaluators {list(store.evaluators)} are not the panel "
                             f"{self.evaluators}")
        self._tokens = evaluator_tokens(os.path.dirname(os.path.abspath(store.path)), self.evaluators)
        try:
            server = _Server((self.host, self.port), self)
        except OSError as err:
            raise OSError(f"WebBallot: cannot listen on {self.host}:{self.port} ({err}); "
                          "choose another ballot.port (0: any free port)") from err
        self._store, self._server = store, server
        self._thread = threading.Thread(target=server.serve_forever, name="web-ballot", daemon=True)
        self._thread.start()
        self.print_links()

    def print_links(self) -> None:
        """Each evaluator's link, with its QR code in the terminal when segno is installed."""
        segno = optional("segno")
        self.out.write("\nballot=web: each evaluator opens their own link (keep it to yourself):\n")
        for evaluator, url in self.links.items():
            self.out.write(f"  {evaluator}: {url}\n")
            if segno is not None:
                segno.make(url).terminal(out=self.out, compact=True)
        if segno is None:
            self.out.write(f"QR codes of the links need segno: {install_command('web')}\n")
        self.out.flush()

    def collect(self, trial: TrialForVote, attempt: int, store: VoteStore) -> None:
        """Open `trial` on every page and return once every evaluator has voted on it (votes cast on
        this attempt before a restart count)."""
        if store is not self._store:
            raise RuntimeError("WebBallot.collect: the ballot serves another store (or none); "
                               "open it on this one with ballot_session(ballot, store)")
        with self._changed:
            self._open = OpenTrial(trial, attempt, secrets.token_urlsafe(9))
            self._changed.notify_all()
            log.info("%s: open for votes on the evaluators' pages", trial.key)
            try:
                self._changed.wait_for(lambda: self._server is None or store.is_complete(trial.key))
                if self._server is None:
                    raise BallotClosedError(f"WebBallot: closed while {trial.key} was open for votes; "
                                            "re-run to resume (the votes cast are kept)")
                self._closed_refs.add(self._open.ref)
            finally:
                self._open = None

    def close(self) -> None:
        """Stop serving; a `collect` waiting for votes raises BallotClosedError."""
        with self._changed:
            server, thread, self._server = self._server, self._thread, None
            self._changed.notify_all()
        if server is not None:
            server.shutdown()
            server.server_close()
            thread.join()

    def __enter__(self) -> "WebBallot":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- requests (called from the server's threads) ---------------------------------------------
    def evaluator_of(self, token: str | None) -> str:
        """The evaluator the token belongs to; 401 without one, 403 for an unknown one."""
        if not token:
            raise BallotRequestError(HTTPStatus.UNAUTHORIZED, "missing token: open your own link (…/?token=…)")
        for evaluator, known in self._tokens.items():
            if secrets.compare_digest(token.encode(), known.encode()):
                return evaluator
        raise BallotRequestError(HTTPStatus.FORBIDDEN, "unknown token: open the link you were given")

    def state(self, token: str | None) -> dict[str, Any]:
        """What the evaluator's page shows now: never another evaluator's vote."""
        with self._changed:
            evaluator = self.evaluator_of(token)
            state = {"evaluator": evaluator, "poll_s": self.poll_interval_s, "trial_closed": bool(self._closed_refs)}
            current = self._open
            if current is None or self._store.is_complete(current.trial.key):
                return {**state, "state": "waiting"}
            mine = self._store.votes_of(current.trial.key, current.attempt).get(evaluator)
            key = current.trial.key
            return {**state, "state": "open", "trial": {"ref": current.ref, "case": key.case, "trial": key.trial},
                    "your_vote": None if mine is None else ("success" if mine else "failure"),
                    "videos": trial_videos(current.trial) if self.show_video else []}

    def vote(self, token: str | None, body: bytes) -> dict[str, Any]:
        """Store the evaluator's vote on the open trial (replacing theirs while it is open); wakes the sweep."""
        with self._changed:
            evaluator = self.evaluator_of(token)
            ref, choice = parse_vote(body)
            current = self._open
            if ref in self._closed_refs or (current is not None and ref == current.ref
                                            and self._store.is_complete(current.trial.key)):
                raise BallotRequestError(HTTPStatus.CONFLICT, "this trial is closed: every evaluator has voted")
            if current is None or ref != current.ref:
                raise BallotRequestError(HTTPStatus.CONFLICT, f"trial {ref!r} is not the trial open for votes")
            try:
                self._store.change_vote(current.trial.key, current.attempt, evaluator, CHOICES[choice])
            except VoteStoreError as err:
                raise BallotRequestError(HTTPStatus.CONFLICT, "the trial is no longer open for votes") from err
            self._changed.notify_all()
            return {"ok": True, "your_vote": choice}

    def video_path(self, token: str | None, name: str) -> str:
        """The file (links resolved) of the open trial's video `name`, for a valid token only."""
        with self._changed:
            self.evaluator_of(token)
            current = self._open
            if not self.show_video or current is None or name not in trial_videos(current.trial):
                raise BallotRequestError(HTTPStatus.NOT_FOUND, f"no video {name!r} for the open trial")
            return os.path.realpath(os.path.join(current.trial.record_dir, name))


def _turn_away(connection: socket.socket) -> None:
    """Answer 503 without reading the request or waiting on the client, and close the connection."""
    try:
        connection.setblocking(False)
        connection.send(_TURNED_AWAY)
    except OSError:
        pass
    connection.close()


def _cut_off(connection: socket.socket) -> None:
    """End a connection another thread serves: its reads return at once, as if the client had left."""
    try:
        connection.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


class _Server(ThreadingHTTPServer):
    """The ballot's HTTP server: a thread per connection and at most MAX_CONNECTIONS of them. When all are
    taken, the oldest connection whose request has not fully arrived is cut off for the new one (a phone
    sends its request at once), so clients that connect and send nothing can neither lock the evaluators
    out nor use up the process's file descriptors; with none to cut off, the new one gets a 503."""

    daemon_threads = True
    request_queue_size = 64  # connections the system holds until they are accepted

    def __init__(self, address: tuple[str, int], ballot: WebBallot) -> None:
        self.ballot = ballot  # the handler's way back
        self._lock = threading.Lock()
        self._connections: dict[socket.socket, bool] = {}  # served now, oldest first: is its request arriving?
        super().__init__(address, _Handler)

    def process_request(self, request: socket.socket, client_address: Any) -> None:
        if not self._admit(request):
            _turn_away(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._forget(request)
            raise

    def process_request_thread(self, request: socket.socket, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._forget(request)

    def _admit(self, request: socket.socket) -> bool:
        """Count `request` among the connections served, cutting off the oldest still arriving when all
        are taken; False when every one is being answered."""
        with self._lock:
            if len(self._connections) >= MAX_CONNECTIONS:
                arriving = next((c for c, waiting in self._connections.items() if waiting), None)
                if arriving is None:
                    return False
                del self._connections[arriving]
                _cut_off(arriving)
            self._connections[request] = True
            return True

    def request_arrived(self, request: socket.socket) -> None:
        """`request` has arrived whole (a vote: its body too) and is being answered: it is no longer cut
        off for others."""
        with self._lock:
            if request in self._connections:
                self._connections[request] = False

    def _forget(self, request: socket.socket) -> None:
        with self._lock:
            self._connections.pop(request, None)

    def handle_error(self, request: socket.socket, client_address: Any) -> None:
        """A client that went away (or stopped reading) is one debug line; anything else a traceback."""
        err = sys.exc_info()[1]
        if isinstance(err, (ConnectionError, TimeoutError)):
            log.debug("%s went away (%s)", client_address[0], type(err).__name__)
        else:
            super().handle_error(request, client_address)


class _Handler(BaseHTTPRequestHandler):
    """Routes a request to the server's WebBallot and answers it (JSON errors for every refusal)."""

    server_version = "diffusion-framework-ballot"
    ROUTES = {"/": "GET", "/api/state": "GET", "/api/vote": "POST"}
    timeout = REQUEST_TIMEOUT_S  # the connection's socket timeout

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        log.debug("%s %s", self.address_string(), redact(format % args))

    @property
    def ballot(self) -> WebBallot:
        return self.server.ballot  # type: ignore[attr-defined]

    def _send_head(self, status: HTTPStatus, content_type: str, length: int,
                   headers: Mapping[str, str] | None = None) -> None:
        self.server.request_arrived(self.connection)  # type: ignore[attr-defined]  # (a vote's: already)
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(length))
        self.send_header("Cache-Control", "no-store")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        self.end_headers()

    def _send(self, status: HTTPStatus, body: bytes, content_type: str,
              headers: Mapping[str, str] | None = None) -> None:
        self._send_head(status, content_type, len(body), headers)
        self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload: Mapping[str, Any], headers: Mapping[str, str] | None = None) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json", headers)

    def _handle(self) -> None:
        url = urlsplit(self.path)
        token = parse_qs(url.query).get("token", [None])[0]
        try:
            video = _VIDEO_PATH.match(url.path)
            allowed = "GET" if video else self.ROUTES.get(url.path)
            if allowed is None:
                raise BallotRequestError(HTTPStatus.NOT_FOUND, f"no such path {url.path!r}")
            if self.command != allowed:
                raise BallotRequestError(HTTPStatus.METHOD_NOT_ALLOWED,
                                         f"{url.path} takes {allowed}, not {self.command}", {"Allow": allowed})
            if video:
                self._send_file(self.ballot.video_path(token, video.group(1)))
            elif url.path == "/":
                self._send(HTTPStatus.OK, self.ballot.page, "text/html; charset=utf-8")
            elif url.path == "/api/state":
                self._json(HTTPStatus.OK, self.ballot.state(token))
            else:
                self._json(HTTPStatus.OK, self.ballot.vote(token, self._body()))
        except BallotRequestError as err:
            self._json(err.status, {"error": err.message}, err.headers)

    do_GET = do_POST = do_PUT = do_DELETE = do_PATCH = _handle

    def _body(self) -> bytes:
        """The request's body: Content-Length bytes (plain decimal, at most MAX_BODY_BYTES), arrived in time."""
        length = (self.headers.get("Content-Length") or "").strip(" \t")
        if not _DECIMAL.fullmatch(length):
            raise BallotRequestError(HTTPStatus.BAD_REQUEST, "a vote needs a JSON body and its Content-Length in "
                                                             f"decimal bytes, got Content-Length {_shown(length, 20)}")
        if len(length) > 9 or int(length) > MAX_BODY_BYTES:  # (Python refuses int() of thousands of digits)
            raise BallotRequestError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"a vote is at most {MAX_BODY_BYTES} bytes, "
                                                                          f"got Content-Length {_shown(length, 20)}")
        size = int(length)
        try:
            body = self.rfile.read(size)
        except TimeoutError as err:
            raise BallotRequestError(HTTPStatus.REQUEST_TIMEOUT,
                                     f"the body did not arrive within {REQUEST_TIMEOUT_S:g} s") from err
        if len(body) < size:
            raise BallotRequestError(HTTPStatus.BAD_REQUEST, f"the body ended after {len(body)} of its "
                                                             f"Content-Length {size} bytes")
        self.server.request_arrived(self.connection)  # type: ignore[attr-defined]  # before the vote is stored
        return body

    def _send_file(self, path: str) -> None:
        """The video, whole or the byte range asked for (phone browsers play mp4 only with ranges), sent
        in parts of VIDEO_CHUNK_BYTES."""
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            start, end = self._byte_range(size)
            partial = (start, end) != (0, size - 1)
            self._send_head(HTTPStatus.PARTIAL_CONTENT if partial else HTTPStatus.OK, "video/mp4", end - start + 1,
                            {"Accept-Ranges": "bytes",
                             **({"Content-Range": f"bytes {start}-{end}/{size}"} if partial else {})})
            f.seek(start)
            left = end - start + 1
            while left > 0 and (chunk := f.read(min(VIDEO_CHUNK_BYTES, left))):
                self.wfile.write(chunk)
                left -= len(chunk)

    def _byte_range(self, size: int) -> tuple[int, int]:
        """(first, last) byte of a file of `size` bytes that the request's Range asks for (all without one)."""
        start, end = 0, size - 1
        asked = _RANGE.match(self.headers.get("Range", ""))
        if asked and (asked.group(1) or asked.group(2)):
            if asked.group(1):
                start, end = int(asked.group(1)), min(int(asked.group(2) or size - 1), size - 1)
            else:
                start = max(size - int(asked.group(2)), 0)
            if start > end:
                raise BallotRequestError(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE, f"range outside 0..{size - 1}",
                                         {"Content-Range": f"bytes */{size}"})
        return start, end
