"""ballot=web keeps serving the evaluators: clients that never finish a request cannot stall it or
exhaust its file descriptors, malformed requests get a 400 (never a traceback), a client going away is
one debug line, only the record dir's own videos are served, tokens stay out of the logs and the vote
file is private. Real server on 127.0.0.1, real sockets, a real SQLite file."""
import http.client
import io
import json
import logging
import math
import os
import selectors
import socket
import sqlite3
import stat
import struct
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing, contextmanager
from dataclasses import dataclass

import pytest

from diffusion_framework.configs import compose_config
from diffusion_framework.eval.ballot import TrialForVote, WebBallotConfig, ballot_session, make_ballot
from diffusion_framework.eval.votes import TrialKey, VoteStore
from diffusion_framework.eval.web_ballot import WebBallot

PANEL = ["ann", "bob"]
KEY = TrialKey("ckpt", 0, 0)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOGGER = "diffusion_framework.eval.web_ballot"


def new_store(eval_dir) -> tuple[VoteStore, int]:
    """A vote store with trial KEY's rollout recorded (votes may be cast on it) and its attempt."""
    store = VoteStore(os.path.join(eval_dir, "votes.sqlite"), PANEL)
    attempt = store.begin_trial(KEY, 0)
    store.record_rollout(KEY, attempt, True, {})
    return store, attempt


@dataclass
class Served:
    ballot: WebBallot
    store: VoteStore
    address: tuple[str, int]
    tokens: dict[str, str]
    record_dir: str

    def url(self, path: str, evaluator: str = "ann") -> str:
        return f"{path}?token={self.tokens[evaluator]}"


@contextmanager
def open_trial(tmp_path, video: bytes = b"an mp4 " * 10):
    """The web ballot serving trial KEY, open for votes, with `video` as its camera_0.mp4."""
    record_dir = os.path.join(tmp_path, "trial")
    os.makedirs(record_dir)
    with open(os.path.join(record_dir, "camera_0.mp4"), "wb") as f:
        f.write(video)
    store, attempt = new_store(tmp_path)
    ballot = WebBallot(PANEL, host="127.0.0.1", port=0, link_host=None, poll_interval_s=0.5, show_video=True,
                       out=io.StringIO())
    with store, ThreadPoolExecutor(1) as pool, ballot_session(ballot, store):
        pool.submit(ballot.collect, TrialForVote(KEY, True, record_dir), attempt, store)
        tokens = {e: u.split("token=")[1] for e, u in ballot.links.items()}
        deadline = time.monotonic() + 5
        while ballot.state(tokens["ann"])["state"] != "open":
            assert time.monotonic() < deadline, "the trial never opened"
            time.sleep(0.01)
        yield Served(ballot, store, ballot.address, tokens, record_dir)


def call(address, method: str, path: str, body=None, timeout: float = 5) -> tuple[int, object]:
    """(status, JSON answer or bytes) of one request made as a browser makes it."""
    data = body if body is None or isinstance(body, bytes) else json.dumps(body).encode()
    conn = http.client.HTTPConnection(*address, timeout=timeout)
    try:
        conn.request(method, path, body=data, headers={"Content-Type": "application/json"} if data else {})
        answer = conn.getresponse()
        raw = answer.read()
        return answer.status, json.loads(raw) if answer.getheader("Content-Type") == "application/json" else raw
    finally:
        conn.close()


def raw_request(address, data: bytes, timeout: float = 5) -> tuple[int, bytes]:
    """(status, body) of the server's answer to the bytes `data`, sent as they are."""
    with socket.create_connection(address, timeout=timeout) as s:
        s.sendall(data)
        answer = b""
        while chunk := s.recv(65536):
            answer += chunk
    assert answer, f"the server closed the connection without an answer to {data[:80]!r}"
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


def no_traceback(capfd) -> None:
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception occurred" not in err, err


# -- 5: clients that never finish a request --------------------------------------------------

FD_LIMIT = 160   # the evaluation's RLIMIT_NOFILE: 200 held connections would exhaust it
EVALUATION = f"""
import contextlib, json, os, resource, sys, threading
from diffusion_framework.eval.ballot import TrialForVote
from diffusion_framework.eval.votes import TrialKey, VoteStore
from diffusion_framework.eval.web_ballot import WebBallot
resource.setrlimit(resource.RLIMIT_NOFILE, ({FD_LIMIT}, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
eval_dir = sys.argv[1]
store = VoteStore(os.path.join(eval_dir, "votes.sqlite"), {PANEL!r})
key = TrialKey(*{tuple(vars(KEY).values())!r})
attempt = store.begin_trial(key, 0)
store.record_rollout(key, attempt, True, {{}})
ballot = WebBallot({PANEL!r}, host="127.0.0.1", port=0, link_host=None, poll_interval_s=1, show_video=False,
                   out=sys.stderr)
ballot.open(store)
threading.Thread(target=ballot.collect, args=(TrialForVote(key, True), attempt, store), daemon=True).start()
print(json.dumps({{"address": ballot.address, "links": ballot.links}}), flush=True)
for _ in sys.stdin:   # each line: the evaluation opens 50 files and says whether it could
    try:
        with contextlib.ExitStack() as files:
            for i in range(50):
                files.enter_context(open(os.path.join(eval_dir, f"f{{i}}.txt"), "w")).write("x")
        print("ok", flush=True)
    except OSError as err:
        print(f"error {{err}}", flush=True)
ballot.close()
store.close()
"""


def read_line(proc, timeout: float) -> str:
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout), f"the evaluation said nothing within {timeout} s"
    return proc.stdout.readline().decode().strip()


def half_open(address, n: int, within_s: float = 5) -> list[socket.socket]:
    """`n` connections that send part of a request (a request line cut short, or some headers) and then
    nothing. Opened one every few milliseconds (the server takes each off its short listen queue) and
    without blocking, so a server that stops accepting cannot stall the test."""
    partial = [b"GET /api/sta", b"GET /api/state?token=x HTTP/1.1\r\nHost: ballot\r\n", b"POST /api/vote HTTP/1.1\r\n"]
    socks, sel = [], selectors.DefaultSelector()
    for i in range(n):
        s = socket.socket()
        s.setblocking(False)
        s.connect_ex(address)
        socks.append(s)
        sel.register(s, selectors.EVENT_WRITE, partial[i % len(partial)])
        time.sleep(0.005)
    deadline = time.monotonic() + within_s
    while sel.get_map() and time.monotonic() < deadline:
        for key, _ in sel.select(0.1):
            sel.unregister(key.fileobj)
            if key.fileobj.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0:
                try:
                    key.fileobj.send(key.data)
                except OSError:
                    pass
    sel.close()
    return socks


def timed_call(address, method, path, body=None) -> tuple[float, object, object]:
    """(seconds, status or the error, answer) of a phone's request, given at most 1 s."""
    start = time.monotonic()
    try:
        status, answer = call(address, method, path, body, timeout=1)
    except OSError as err:
        status, answer = repr(err), None
    return time.monotonic() - start, status, answer


def test_200_half_open_connections_leave_a_phone_served_within_1s_and_the_evaluation_writing(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", EVALUATION, str(tmp_path)], cwd=REPO, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE)
    held = []
    try:
        served = json.loads(read_line(proc, 60))
        address, token = tuple(served["address"]), served["links"]["ann"].split("token=")[1]
        held = half_open(address, 200)
        time.sleep(0.5)                                   # the server has taken what it takes of them
        phone = {"page": timed_call(address, "GET", f"/?token={token}"),
                 "state": timed_call(address, "GET", f"/api/state?token={token}")}
        ref = phone["state"][2]["trial"]["ref"] if phone["state"][1] == 200 else "unknown"
        phone["vote"] = timed_call(address, "POST", f"/api/vote?token={token}", {"trial": ref, "vote": "success"})
        proc.stdin.write(b"open 50 files\n")
        proc.stdin.flush()
        evaluation = read_line(proc, 10)
        answered = {k: (t < 1, s) for k, (t, s, _) in phone.items()}
        assert (answered, evaluation) == (dict.fromkeys(phone, (True, 200)), "ok"), (phone, evaluation)
        with closing(sqlite3.connect(tmp_path / "votes.sqlite")) as db:
            assert db.execute("SELECT evaluator, vote FROM votes").fetchall() == [("ann", 1)]
    finally:
        for s in held:
            s.close()
        proc.stdin.close()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_request_that_never_arrives_is_dropped_after_a_few_seconds(tmp_path):
    with open_trial(tmp_path) as served:
        start = time.monotonic()
        with socket.create_connection(served.address, timeout=15) as s:
            s.sendall(b"GET /api/state?token=x HTTP/1.1\r\n")   # and nothing more
            try:
                s.recv(1024)                                    # the server closes it (or answers 408)
            except socket.timeout:
                pytest.fail("the server kept a silent connection open for 15 s")
        assert time.monotonic() - start < 10
        assert call(served.address, "GET", served.url("/api/state"))[0] == 200


# -- 6: malformed requests, disconnects, config, videos, logs, file modes ---------------------

@pytest.mark.parametrize("length, status", [("\u00b2", 400), ("-1", 400), ("1e3", 400), ("0x10", 400),
                                            ("", 400), ("9" * 5000, 413), ("4097", 413)])
def test_a_content_length_that_is_not_a_plain_decimal_in_bounds_is_refused(tmp_path, capfd, length, status):
    with open_trial(tmp_path) as served:
        head = f"POST /api/vote HTTP/1.1\r\nHost: ballot\r\nContent-Length: {length}\r\n\r\n".encode("latin-1")
        got, answer = raw_request(served.address, head + b"{}")      # no token: refused all the same
        assert got == status and "Content-Length" in json.loads(answer)["error"], answer
        assert call(served.address, "GET", served.url("/api/state"))[0] == 200
    no_traceback(capfd)


def test_a_vote_of_the_wrong_shape_is_refused_naming_the_field(tmp_path, capfd):
    with open_trial(tmp_path) as served:
        ref = served.ballot.state(served.tokens["ann"])["trial"]["ref"]
        vote = served.url("/api/vote")
        cases = [({"trial": [ref], "vote": "success"}, "trial must be a string (the open trial's ref), got ["),
                 ({"trial": {"a": ref}, "vote": "success"}, "trial must be a string (the open trial's ref), got {"),
                 ({"trial": None, "vote": "success"}, "trial must be a string (the open trial's ref), got None"),
                 ({"trial": ref, "vote": ["success"]}, "vote must be one of ['failure', 'success'], got ["),
                 ({"trial": ref, "vote": {"success": 1}}, "vote must be one of ['failure', 'success'], got {"),
                 ({"trial": ref, "vote": 1}, "vote must be one of ['failure', 'success'], got 1"),
                 (b"[" * 2000 + b"]" * 2000, "nested too deeply"),
                 (b'{"trial": ' + b"[" * 2000 + b"]" * 2000 + b', "vote": "success"}', "nested too deeply"),
                 (b"[" * 4000, "nested too deeply")]
        for body, message in cases:
            status, answer = call(served.address, "POST", vote, body)
            assert (status, message in answer["error"]) == (400, True), (body[:40], status, answer)
        assert served.store.votes_of(KEY, 1) == {}
        assert call(served.address, "POST", vote, {"trial": ref, "vote": "failure"}) == (
            200, {"ok": True, "your_vote": "failure"})
    no_traceback(capfd)


def test_a_client_that_goes_away_is_one_debug_line_without_traceback(tmp_path, capfd, caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    with open_trial(tmp_path, video=os.urandom(8 << 20)) as served:
        s = socket.create_connection(served.address, timeout=5)
        s.sendall(f"GET {served.url('/video/camera_0.mp4')} HTTP/1.1\r\nHost: ballot\r\n\r\n".encode())
        assert s.recv(1024).startswith(b"HTTP/1.0 200")
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()                                        # the phone closes the tab mid-video: a reset
        deadline = time.monotonic() + 5
        gone = []
        while not gone and time.monotonic() < deadline:
            gone = [r for r in caplog.records if "went away" in r.getMessage()]
            time.sleep(0.05)
        assert call(served.address, "GET", served.url("/api/state"))[0] == 200
    no_traceback(capfd)
    assert len(gone) == 1 and gone[0].levelno == logging.DEBUG and gone[0].exc_info is None
    assert served.tokens["ann"] not in gone[0].getMessage()


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 0, -1, 3601])
def test_poll_interval_must_be_a_finite_sane_number_of_seconds(value):
    with pytest.raises(ValueError, match=r"ballot\.poll_interval_s must be .* got"):
        WebBallotConfig(poll_interval_s=value)
    with pytest.raises(ValueError, match=r"ballot\.poll_interval_s must be"):
        WebBallot(PANEL, host="127.0.0.1", port=0, link_host=None, poll_interval_s=value, show_video=True)


def test_poll_interval_inf_on_the_command_line_is_a_clear_error():
    cfg = compose_config("eval_real", ["run_dir=x", "ballot=web", "ballot.poll_interval_s=inf"])
    with pytest.raises(ValueError, match=r"ballot\.poll_interval_s must be a finite number .* got inf"):
        make_ballot(cfg.ballot, PANEL)
    assert WebBallotConfig(poll_interval_s=2.5).poll_interval_s == 2.5


def test_only_the_record_dirs_own_regular_videos_are_served(tmp_path):
    outside = tmp_path / "private.key"
    outside.write_bytes(b"secret")
    with open_trial(tmp_path) as served:
        os.symlink(outside, os.path.join(served.record_dir, "secret.mp4"))
        os.symlink("/etc/passwd", os.path.join(served.record_dir, "passwd.mp4"))
        os.mkdir(os.path.join(served.record_dir, "folder.mp4"))
        assert served.ballot.state(served.tokens["ann"])["videos"] == ["camera_0.mp4"]
        for name in ("secret.mp4", "passwd.mp4", "folder.mp4"):
            status, answer = call(served.address, "GET", served.url(f"/video/{name}"))
            assert status == 404 and f"no video {name!r}" in answer["error"], (name, status, answer)
        assert call(served.address, "GET", served.url("/video/camera_0.mp4")) == (200, b"an mp4 " * 10)


def test_tokens_never_reach_the_logs(tmp_path, caplog):
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    with open_trial(tmp_path) as served:
        token = served.tokens["ann"]
        ref = served.ballot.state(token)["trial"]["ref"]
        assert call(served.address, "GET", served.url("/"))[0] == 200
        assert call(served.address, "GET", served.url("/api/state"))[0] == 200
        assert call(served.address, "POST", served.url("/api/vote"), {"trial": ref, "vote": "success"})[0] == 200
        assert call(served.address, "GET", f"/api/state?x=1&token={token}&y=2")[0] == 200
        assert raw_request(served.address, f"GET /?token={token} junk HTTP/1.1\r\n\r\n".encode())[0] == 400
    lines = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert lines and all(token not in line for line in lines), lines
    assert sum("?***" in line for line in lines) >= 5, lines


def test_the_vote_file_and_its_journal_are_private_whatever_the_umask(tmp_path):
    previous = os.umask(0)
    try:
        store, attempt = new_store(tmp_path)
        with store:
            store.cast_vote(KEY, attempt, "ann", True)
            files = {n: stat.S_IMODE(os.stat(tmp_path / n).st_mode)
                     for n in ("votes.sqlite", "votes.sqlite-wal", "votes.sqlite-shm")}
        assert files == dict.fromkeys(files, 0o600)
        os.chmod(tmp_path / "votes.sqlite", 0o644)                  # a file written before
        with VoteStore(tmp_path / "votes.sqlite", PANEL) as again:
            assert again.votes_of(KEY, attempt) == {"ann": True}
        assert stat.S_IMODE(os.stat(tmp_path / "votes.sqlite").st_mode) == 0o600
    finally:
        os.umask(previous)
