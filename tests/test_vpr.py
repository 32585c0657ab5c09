"""VPR arithmetic: the all-positive rule, Wilson intervals against hand-computed values, ballots."""
import pytest

from diffusion_framework.eval.ballot import SimBallot, TerminalBallot, TrialForVote, make_ballot
from diffusion_framework.eval.votes import TrialKey
from diffusion_framework.eval.vpr import Rate, TrialOutcome, trial_positive, vpr_table, wilson_interval


# Hand computation, z = 1.96: centre = (p + z^2/2n) / (1 + z^2/n),
# half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n).
# 4/5: centre 1.18415/1.76829 = 0.66965, half 1.96*0.26536/1.76829 = 0.29412.
@pytest.mark.parametrize("k, n, lo, hi", [
    (4, 5, 0.3755, 0.9638),
    (1, 5, 0.0362, 0.6245),
    (0, 5, 0.0, 0.4345),
    (5, 5, 0.5655, 1.0),
    (14, 20, 0.4810, 0.8545),
    (0, 1, 0.0, 0.7935),
])
def test_wilson_matches_hand_values(k, n, lo, hi):
    got_lo, got_hi = wilson_interval(k, n)
    assert got_lo == pytest.approx(lo, abs=5e-4)
    assert got_hi == pytest.approx(hi, abs=5e-4)


def test_wilson_is_symmetric_and_shrinks_with_n():
    lo, hi = wilson_interval(1, 5)
    lo4, hi4 = wilson_interval(4, 5)
    assert (lo, hi) == pytest.approx((1 - hi4, 1 - lo4))
    width5 = hi4 - lo4
    lo40, hi40 = wilson_interval(32, 40)
    assert hi40 - lo40 < width5 / 2


@pytest.mark.parametrize("k, n", [(0, 0), (6, 5), (-1, 5)])
def test_wilson_rejects_impossible_counts(k, n):
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(k, n)


def test_all_positive_rule():
    assert trial_positive({"a": True, "b": True, "c": True, "d": True})
    assert not trial_positive({"a": True, "b": True, "c": False, "d": True})
    assert not trial_positive([False, False])
    with pytest.raises(ValueError, match="at least one vote"):
        trial_positive({})


def test_vpr_table_per_case_checkpoint_overall():
    yes = {"a": True, "b": True}
    split = {"a": True, "b": False}
    outcomes = [TrialOutcome("e10", 0, t, yes) for t in range(4)] + [TrialOutcome("e10", 0, 4, split)]
    outcomes += [TrialOutcome("e10", 1, t, split) for t in range(5)]
    outcomes += [TrialOutcome("e20", 0, t, yes) for t in range(5)]
    table = vpr_table(outcomes)
    assert table.per_case[("e10", 0)] == Rate(4, 5)
    assert table.per_case[("e10", 1)] == Rate(0, 5)
    assert table.per_checkpoint == {"e10": Rate(4, 10), "e20": Rate(5, 5)}
    assert table.overall == Rate(9, 15)
    assert table.checkpoints == ["e10", "e20"] and table.cases == [0, 1]
    assert str(Rate(4, 5)) == "0.80 [0.38, 0.96] (n=5)"
    assert vpr_table([]).overall is None


def test_true_success_comes_from_the_predicate_beside_the_vpr():
    yes, split = {"a": True, "b": True}, {"a": True, "b": False}
    # e10 case 0: the predicate says success 5 times, b errs once -> VPR 4/5, true success 5/5.
    outcomes = [TrialOutcome("e10", 0, t, split if t == 0 else yes, success=True) for t in range(5)]
    # e10 case 1: one success by the predicate that b voted down -> VPR 0/5, true success 1/5.
    outcomes += [TrialOutcome("e10", 1, t, split, success=t == 0) for t in range(5)]
    outcomes += [TrialOutcome("e20", 0, t, yes) for t in range(5)]                          # hardware: unknown
    outcomes += [TrialOutcome("e30", 0, 0, yes, success=True), TrialOutcome("e30", 0, 1, yes, success=None)]
    table = vpr_table(outcomes)
    assert (table.vpr("e10", 0), table.success("e10", 0)) == (Rate(4, 5), Rate(5, 5))
    assert (table.vpr("e10", 1), table.success("e10", 1)) == (Rate(0, 5), Rate(1, 5))
    assert (table.vpr("e10"), table.success("e10")) == (Rate(4, 10), Rate(6, 10))
    # A group with any unknown verdict has no success rate; its VPR is unaffected.
    assert table.success_per_case == {("e10", 0): Rate(5, 5), ("e10", 1): Rate(1, 5)}
    assert table.success_per_checkpoint == {"e10": Rate(6, 10)}
    assert table.vpr("e20") == Rate(5, 5) and table.success("e20") is None and table.success("e30", 0) is None
    assert table.success_overall is None and table.overall == Rate(11, 17)
    assert vpr_table(outcomes[:10]).success_overall == Rate(6, 10)
    assert vpr_table([]).success_overall is None and vpr_table([]).success_per_checkpoint == {}
    assert Rate(6, 10).as_dict("success") == {"success": 0.6, **{k: v for k, v in Rate(6, 10).as_dict().items()
                                                               if k != "vpr"}}


def _trial(i, success=True):
    return TrialForVote(TrialKey("epoch=0050", i % 3, i), success=success)


def test_sim_ballot_is_reproducible_and_errs_at_its_rate():
    panel = ["ann", "bob", "cy", "dee"]
    ballot = SimBallot(panel, error_rate=0.0, error_rates={"dee": 0.3}, seed=7)
    again = SimBallot(panel, error_rate=0.0, error_rates={"dee": 0.3}, seed=7)
    votes = [[ballot.vote(e, _trial(i)) for e in panel] for i in range(400)]
    assert votes == [[again.vote(e, _trial(i)) for e in panel] for i in range(400)]
    assert all(v[0] and v[1] and v[2] for v in votes)            # perfect evaluators
    dee_wrong = sum(not v[3] for v in votes) / len(votes)
    assert 0.23 < dee_wrong < 0.37
    assert all(not ballot.vote("ann", _trial(i, success=False)) for i in range(50))
    other_seed = SimBallot(panel, error_rate=0.0, error_rates={"dee": 0.3}, seed=8)
    assert [other_seed.vote("dee", _trial(i)) for i in range(400)] != [v[3] for v in votes]


def test_sim_ballot_rejects_bad_config_and_hardware_trials():
    with pytest.raises(ValueError, match="unknown evaluators"):
        SimBallot(["a"], error_rate=0.0, error_rates={"zed": 0.1}, seed=0)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        SimBallot(["a"], error_rate=1.5, error_rates={}, seed=0)
    with pytest.raises(ValueError, match="success predicate"):
        SimBallot(["a"], error_rate=0.0, error_rates={}, seed=0).vote("a", TrialForVote(TrialKey("c", 0, 0), success=None))
    with pytest.raises(ValueError, match="ballot config: no _target_"):
        make_ballot({"kind": "email"}, ["a"])


def test_terminal_ballot_hides_votes_and_reasks_on_bad_keys():
    answers = iter(["maybe", "Y", "n"])
    prompts, shown = [], []

    def prompt(text):
        prompts.append(text)
        return next(answers)

    ballot = TerminalBallot(["ann", "bob"], clear_screen=True, prompt=prompt, show=shown.append)
    trial = TrialForVote(TrialKey("epoch=0100", 2, 3))
    assert ballot.vote("ann", trial) is True
    assert ballot.vote("bob", trial) is False
    assert prompts == ["ann [y/n]: ", "ann [y/n]: ", "bob [y/n]: "]
    text = "\n".join(shown)
    assert "'maybe' is not a vote" in text and "epoch=0100 case 2 trial 3" in text
    # No message ever reveals a vote to the next evaluator.
    assert not any(word in text.lower() for word in ("positive", "negative", "voted y", "voted n"))
    assert shown.count("\033[2J\033[H") == 2


@pytest.mark.parametrize("choice, kind", [("sim", SimBallot), ("terminal", TerminalBallot)])
def test_ballot_config_groups_compose(repo_root, choice, kind):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=f"{repo_root}/conf", version_base="1.3"):
        cfg = compose(config_name="eval_real", overrides=["run_dir=outputs/x", f"ballot={choice}",
                                                           "ballot.error_rate=0.1" if choice == "sim" else "n_trials=5"])
    assert cfg.eval_dir == "outputs/x/eval" and len(cfg.evaluators) == 4 and cfg.n_trials == 5
    ballot = make_ballot(cfg.ballot, list(cfg.evaluators))
    assert isinstance(ballot, kind)
    if choice == "sim":
        assert ballot.error_rates == {e: 0.1 for e in cfg.evaluators}
