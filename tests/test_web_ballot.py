"""ballot=web: four evaluators vote on their own (headless Chromium) pages through a real server while a
sweep waits for them; the stored votes are those of the simulated panel making the same decisions."""
import io
import json
import os
import shutil
import sqlite3
import sys
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing, contextmanager

import pytest
from playwright.sync_api import expect, sync_playwright

from diffusion_framework.configs import compose_config
from diffusion_framework.eval.ballot import SimBallot, TrialForVote, ballot_protocol, ballot_session, make_ballot
from diffusion_framework.eval.sweep import CheckpointInfo, RolloutResult, plan, planned_seeds, run_sweep
from diffusion_framework.eval.votes import TrialKey, VoteStore
from diffusion_framework.eval.web_ballot import TOKENS_FILE, BallotClosedError, WebBallot

PANEL = ["ann", "bob", "cy", "dee"]
CHECKPOINT = CheckpointInfo("epoch=0042-secret", "unused.ckpt", 42)   # a name the pages must never show
CASES, N_TRIALS, SEED = [0, 1], 2, 5
ARTIFACTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "artifacts")
PHONE = {"width": 390, "height": 844}
SIM = SimBallot(PANEL, error_rate=0.3, error_rates={}, seed=3)   # the decisions the people make


def succeeded(seed: int) -> bool:
    return seed % 3 != 0


def run_trial(spec):
    """A rollout that 'records' a tiny video and succeeds by its seed."""
    os.makedirs(spec.record_dir, exist_ok=True)
    with open(os.path.join(spec.record_dir, "camera_0.mp4"), "wb") as f:
        f.write(b"not really an mp4 " * 10)
    return RolloutResult(success=succeeded(spec.seed), summary={"seed": spec.seed})


SEEDS = planned_seeds([CHECKPOINT], CASES, N_TRIALS, SEED)
KEYS = plan([CHECKPOINT], CASES, N_TRIALS)


def decision(evaluator: str, key: TrialKey) -> str:
    """What `evaluator` clicks on trial `key`: the simulated evaluator's vote."""
    return "success" if SIM.vote(evaluator, TrialForVote(key, succeeded(SEEDS[key]))) else "failure"


def web_ballot(out=None) -> WebBallot:
    return WebBallot(PANEL, host="127.0.0.1", port=0, link_host=None, poll_interval_s=0.1, show_video=True,
                     out=out or io.StringIO())


def open_store(eval_dir) -> VoteStore:
    return VoteStore(os.path.join(eval_dir, "votes.sqlite"), PANEL, {"seed": SEED})


@contextmanager
def web_sweep(eval_dir, ballot=None):
    """A store, the web ballot serving it and the sweep waiting on it in a thread: yields (store, ballot, future)."""
    ballot = ballot or web_ballot()
    with open_store(eval_dir) as store, ThreadPoolExecutor(1) as pool, ballot_session(ballot, store):  # closed first
        yield store, ballot, pool.submit(run_sweep, [CHECKPOINT], CASES, N_TRIALS, store=store, ballot=ballot,
                                         run_trial=run_trial, eval_dir=str(eval_dir), seed=SEED, progress=False)


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture
def phones(browser):
    """A factory: {evaluator: page} at phone size, each in its own browser context, on the ballot's links."""
    contexts = []

    def open_pages(ballot):
        pages = {}
        for evaluator, url in ballot.links.items():
            contexts.append(browser.new_context(viewport=PHONE))
            pages[evaluator] = contexts[-1].new_page()
            pages[evaluator].goto(url)
        return pages
    yield open_pages
    for context in contexts:
        context.close()


def trial_text(key: TrialKey) -> str:
    return f"Case {key.case} · Trial {key.trial}"


def click_vote(page, key: TrialKey, choice: str, closes: bool = False) -> None:
    """On the page: wait for trial `key`, vote `choice`, wait for the page to show the vote stored (or,
    when it `closes` the trial, for the trial to leave the page)."""
    expect(page.locator("#trial")).to_have_text(trial_text(key))
    page.locator(f"#{choice}").click()
    if closes:
        expect(page.locator("#trial")).not_to_have_text(trial_text(key))
    else:
        expect(page.locator("#status")).to_contain_text(f"Your vote: {choice}.")


def vote_round(pages, key: TrialKey, voters=PANEL) -> None:
    """`voters` vote on trial `key` as decided, one after the other; the last one closes it."""
    for evaluator in voters:
        click_vote(pages[evaluator], key, decision(evaluator, key), closes=evaluator == voters[-1])


def vote_changes(store: VoteStore) -> list[tuple]:
    with closing(sqlite3.connect(store.path)) as db:
        return db.execute("SELECT v.evaluator, c.previous, c.vote FROM vote_changes c JOIN votes v ON v.id=c.vote_id"
                          ).fetchall()


def sim_result(eval_dir):
    """Counted votes and VPR of the same sweep with the simulated ballot."""
    with open_store(eval_dir) as store:
        table = run_sweep([CHECKPOINT], CASES, N_TRIALS, store=store, ballot=SIM, run_trial=run_trial,
                          eval_dir=str(eval_dir), seed=SEED, progress=False)
        return store.counted_votes(), table


def test_four_phones_vote_like_the_simulated_panel_and_the_page_hides_the_checkpoint(tmp_path, phones):
    with web_sweep(tmp_path / "web") as (store, ballot, sweep):
        pages = phones(ballot)
        first = KEYS[0]
        ann = pages["ann"]
        expect(ann.locator("#trial")).to_have_text(trial_text(first))
        expect(ann.locator("#evaluator")).to_have_text("ann")
        expect(ann.locator("#success")).to_be_visible()
        expect(ann.locator("#failure")).to_be_visible()
        expect(ann.locator("video")).to_have_count(1)
        os.makedirs(ARTIFACTS, exist_ok=True)
        shot = os.path.join(ARTIFACTS, "web_ballot_phone.png")
        png = ann.screenshot(path=shot, full_page=True)
        print(f"phone-size screenshot of the ballot page: {shot}")
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and int.from_bytes(png[16:20], "big") == PHONE["width"]
        for page in pages.values():
            assert "epoch" not in page.content() and "secret" not in page.inner_text("body")
        for key in KEYS:
            vote_round(pages, key)
        table = sweep.result(timeout=30)
        for page in pages.values():
            expect(page.locator("#status")).to_have_text("Trial closed, waiting for the next.")
            expect(page.locator("#open")).to_be_hidden()
        web_votes = store.counted_votes()
        assert vote_changes(store) == []
    sim_votes, sim_table = sim_result(tmp_path / "sim")
    assert web_votes == sim_votes and len(web_votes) == len(KEYS) * len(PANEL)
    assert table.per_checkpoint == sim_table.per_checkpoint and table.overall == sim_table.overall


def test_a_vote_changed_before_the_trial_closes_counts_as_changed_and_is_recorded(tmp_path, phones):
    with web_sweep(tmp_path) as (store, ballot, sweep):
        pages = phones(ballot)
        first = KEYS[0]
        final = decision("ann", first)
        click_vote(pages["ann"], first, "failure" if final == "success" else "success")
        click_vote(pages["ann"], first, final)                       # ann changes her mind
        expect(pages["ann"].locator(f"#{final}")).to_have_class("chosen")
        vote_round(pages, first, PANEL[1:])
        for key in KEYS[1:]:
            vote_round(pages, key)
        sweep.result(timeout=30)
        assert ("epoch=0042-secret", first.case, first.trial, "ann", final == "success") in store.counted_votes()
        assert vote_changes(store) == [("ann", int(final != "success"), int(final == "success"))]


def test_a_server_killed_mid_trial_resumes_with_the_votes_cast(tmp_path, phones):
    first = KEYS[0]
    ballot = web_ballot()
    with pytest.raises(BallotClosedError, match="closed while"):
        with web_sweep(tmp_path, ballot) as (store, _, sweep):
            pages = phones(ballot)
            for evaluator in ("ann", "bob"):
                click_vote(pages[evaluator], first, decision(evaluator, first))
            links = ballot.links
            ballot.close()                                   # the server dies after two of four votes
            sweep.result(timeout=30)
    with open(os.path.join(tmp_path, TOKENS_FILE)) as f:
        assert set(json.load(f)) == set(PANEL)
    with web_sweep(tmp_path) as (store, ballot, sweep):     # the same command again
        relinked = ballot.links
        assert [u.split("token=")[1] for u in relinked.values()] == [u.split("token=")[1] for u in links.values()]
        for evaluator, page in pages.items():
            page.goto(relinked[evaluator])                   # the browser reloads (a new port: port=0)
            expect(page.locator("#trial")).to_have_text(trial_text(first))
        for evaluator in ("ann", "bob"):
            mine = decision(evaluator, first)
            expect(pages[evaluator].locator("#status")).to_contain_text(f"Your vote: {mine}.")
            expect(pages[evaluator].locator(f"#{mine}")).to_have_class("chosen")
        for evaluator in ("cy", "dee"):
            expect(pages[evaluator].locator("#status")).to_have_text("Please vote.")
        vote_round(pages, first, ["cy", "dee"])
        for key in KEYS[1:]:
            vote_round(pages, key)
        sweep.result(timeout=30)
        web_votes = store.counted_votes()
        with closing(sqlite3.connect(store.path)) as db:
            assert db.execute("SELECT MAX(attempt), COUNT(*) FROM trials").fetchone() == (1, len(KEYS))
            assert db.execute("SELECT COUNT(*) FROM rollouts").fetchone() == (len(KEYS),)   # not run again
    assert web_votes == sim_result(tmp_path / "sim")[0]


def _request(method, url, body=None, headers=None):
    """(status, body as JSON or bytes) of one HTTP request."""
    data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as answer:
            status, raw, kind = answer.status, answer.read(), answer.headers["Content-Type"]
    except urllib.error.HTTPError as err:
        status, raw, kind = err.code, err.read(), err.headers["Content-Type"]
    return status, json.loads(raw) if kind == "application/json" else raw


def _wait_for(fetch, until, timeout_s=10.0):
    """Poll `fetch()` until `until` holds for its value, and return that (for the sweep's thread to
    open the next trial)."""
    deadline = time.monotonic() + timeout_s
    while not until(value := fetch()):
        assert time.monotonic() < deadline, f"timed out waiting for the ballot; last {value}"
        time.sleep(0.02)
    return value


def _n_stored(store):
    with closing(sqlite3.connect(store.path)) as db:
        return db.execute("SELECT (SELECT COUNT(*) FROM votes), (SELECT COUNT(*) FROM vote_changes)").fetchone()


def test_bad_requests_get_a_4xx_and_store_nothing(tmp_path):
    with web_sweep(tmp_path) as (store, ballot, sweep):
        base = ballot.links["ann"].split("/?")[0]
        tokens = {e: u.split("token=")[1] for e, u in ballot.links.items()}
        state = lambda e: _request("GET", f"{base}/api/state?token={tokens[e]}")[1]  # noqa: E731
        vote = lambda e, body: _request("POST", f"{base}/api/vote?token={tokens[e]}", body)  # noqa: E731


        def next_open(previous=None):
            """The ref of the next trial opened after `previous`."""
            opened = _wait_for(lambda: state("ann"), lambda s: s["state"] == "open" and s["trial"]["ref"] != previous)
            return opened["trial"]["ref"]

        closed_ref = next_open()
        assert state("bob")["trial"]["ref"] == closed_ref and state("ann")["your_vote"] is None
        for evaluator in PANEL:
            assert vote(evaluator, {"trial": closed_ref, "vote": decision(evaluator, KEYS[0])})[0] == 200
        open_ref = next_open(closed_ref)
        before = _n_stored(store)
        assert before == (len(PANEL), 0)
        cases = [
            ("POST", "/api/vote", "", {"trial": open_ref, "vote": "success"}, 401, "missing token"),
            ("POST", "/api/vote", "?token=nope", {"trial": open_ref, "vote": "success"}, 403, "unknown token"),
            ("GET", "/api/state", "?token=", None, 401, "missing token"),
            ("GET", "/api/state", "?token=nope", None, 403, "unknown token"),
            ("GET", "/video/camera_0.mp4", "?token=nope", None, 403, "unknown token"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", {"trial": closed_ref, "vote": "failure"}, 409, "closed"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", {"trial": "stale", "vote": "failure"}, 409,
             "not the trial open"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", b"{not json", 400, "not JSON"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", {"trial": open_ref, "vote": "maybe"}, 400,
             "vote must be one of ['failure', 'success'], got 'maybe'"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", {"vote": "success"}, 400, "expected {"),
            ("POST", "/api/vote", f"?token={tokens['ann']}", [1, 2], 400, "expected {"),
            ("GET", "/api/vote", f"?token={tokens['ann']}", None, 405, "/api/vote takes POST, not GET"),
            ("POST", "/api/state", f"?token={tokens['ann']}", {}, 405, "takes GET"),
            ("DELETE", "/", f"?token={tokens['ann']}", None, 405, "takes GET"),
            ("GET", "/admin", f"?token={tokens['ann']}", None, 404, "no such path '/admin'"),
            ("GET", "/video/actions.npz", f"?token={tokens['ann']}", None, 404, "no such path"),
            ("GET", "/video/other.mp4", f"?token={tokens['ann']}", None, 404, "no video 'other.mp4'"),
        ]
        for method, path, query, body, status, message in cases:
            got, answer = _request(method, base + path + query, body)
            assert (got, message in answer["error"]) == (status, True), (method, path, body, got, answer)
        assert _n_stored(store) == before
        # The video is served to a valid token, whole or by byte range.
        assert state("ann")["videos"] == ["camera_0.mp4"]
        video = f"{base}/video/camera_0.mp4?token={tokens['ann']}"
        status, whole = _request("GET", video)
        assert status == 200 and whole == b"not really an mp4 " * 10
        status, part = _request("GET", video, headers={"Range": "bytes=4-9"})
        assert status == 206 and part == whole[4:10]
        ref = open_ref
        for key in KEYS[1:]:
            for evaluator in PANEL:
                assert vote(evaluator, {"trial": ref, "vote": decision(evaluator, key)})[0] == 200
            if key != KEYS[-1]:
                ref = next_open(ref)
        sweep.result(timeout=30)
        assert state("ann") == {"evaluator": "ann", "poll_s": 0.1, "trial_closed": True, "state": "waiting"}


def test_links_persist_with_qr_codes_and_the_config_builds_the_ballot(tmp_path, monkeypatch):
    cfg = compose_config("eval_real", ["run_dir=x", "ballot=web", "ballot.port=0"])
    ballot = make_ballot(cfg.ballot, PANEL)
    assert isinstance(ballot, WebBallot) and ballot.name == "web" and (ballot.host, ballot.port) == ("127.0.0.1", 0)
    assert ballot_protocol(cfg.ballot) == {"_target_": "diffusion_framework.eval.web_ballot.WebBallot",
                                           "show_video": True}   # a resume may serve elsewhere
    sim = compose_config("eval_real", ["run_dir=x"]).ballot
    assert ballot_protocol(sim) == dict(sim)                      # older eval dirs' protocols are unchanged
    out = io.StringIO()
    with open_store(tmp_path) as store, ballot_session(web_ballot(out), store) as served:
        first = served.links
    printed = out.getvalue()
    assert all(url in printed for url in first.values()) and "▄" in printed   # QR codes drawn with half blocks
    monkeypatch.setitem(sys.modules, "segno", None)                            # segno not installed
    out = io.StringIO()
    with open_store(tmp_path) as store, ballot_session(web_ballot(out), store) as served:
        again = served.links
    assert [u.split("token=")[1] for u in again.values()] == [u.split("token=")[1] for u in first.values()]
    assert "QR codes of the links need segno: pip install -e '.[web]'" in out.getvalue() and "▄" not in out.getvalue()
    with pytest.raises(ValueError, match="port must be 0 .* got 70000"):
        WebBallot(PANEL, host="127.0.0.1", port=70000, link_host=None, poll_interval_s=1, show_video=True)


def test_a_vote_file_from_before_vote_changes_opens_and_keeps_its_votes(tmp_path):
    with open_store(tmp_path) as store:
        attempt = store.begin_trial(KEYS[0], SEEDS[KEYS[0]])
        store.record_rollout(KEYS[0], attempt, True, {})
        store.cast_vote(KEYS[0], attempt, "ann", True)
    with closing(sqlite3.connect(tmp_path / "votes.sqlite")) as db:
        db.execute("DROP TABLE vote_changes")                     # as the files written before ballot=web
    with open_store(tmp_path) as store:
        assert store.votes_of(KEYS[0], attempt) == {"ann": True}
        assert store.open_attempt(KEYS[0], SEEDS[KEYS[0]]) == attempt
        store.change_vote(KEYS[0], attempt, "ann", False)
        assert store.votes_of(KEYS[0], attempt) == {"ann": False} and vote_changes(store) == [("ann", 1, 0)]
