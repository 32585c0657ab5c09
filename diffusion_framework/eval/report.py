"""Results a person can use: VPR tables, the VPR-vs-epoch plot, the best checkpoint, Table I.

Per evaluation (eval dir): ``report.md``, ``vpr.csv``, ``trials.csv`` (what the robot did in each
trial: actions sent and dropped, inference time), ``vpr_vs_epoch.png``, ``best.ckpt`` and
``best.safetensors`` (links to, or copies of, the best checkpoint and its policy file) and
``summary.json``. In simulation every VPR has the predicate's success rate ("true success")
beside it; with held-out trials the chosen checkpoint's re-evaluation is reported apart from
the sweep.
Across runs: ``python -m diffusion_framework.eval.report outputs/`` gathers every
``summary.json`` below a folder into the paper's Table I layout (task x architecture,
best-checkpoint VPR, demo count) and writes ``table1.md`` / ``table1.csv`` there.
"""
from __future__ import annotations

import argparse
import csv
import glob
import io
import json
import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

from diffusion_framework.common.atomic import replaced_atomically, write_atomically, write_json_atomically
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.env.action_queue import COUNT_KEYS
from diffusion_framework.eval.sweep import CheckpointInfo, heldout_name
from diffusion_framework.eval.vpr import Rate, VPRTable, wilson_interval

SUMMARY_KIND = "vpr_eval_summary"
TRUE_SUCCESS = "true success (sim)"


@dataclass(frozen=True)
class EvalInfo:
    """What was evaluated and how: report.md's header and the top of summary.json. `layouts`: the
    case_seed the cases were drawn from and training's, when they differ (sim). `operator_evaluators`:
    evaluators who also collected the training data, `operator_arranger`: the trials' arranger if they did
    (both allowed by allow_operator_evaluators). `operators`: who teleoperated the training demonstrations
    (the Table I gather can split by them); `arrangers`: who arranged their scenes (None: not recorded)."""

    run_dir: str
    task: str
    encoder: str
    denoiser: str
    architecture: str
    n_demos: int
    evaluators: list[str]
    ballot: str
    n_trials: int
    policy: str
    cases: list[int] = field(default_factory=list)
    time_limit_s: float | None = None
    heldout_trials: int = 0
    layouts: dict | None = None
    operator_evaluators: list[str] = field(default_factory=list)
    operator_arranger: str | None = None
    operators: list[str] = field(default_factory=list)
    arrangers: list[str] | None = None
    evaluated_task: str | None = None  # task=<name>: the scenes of a task other than the policy's (`task`)


def small_sample_note(n_per_case: int | None) -> str:
    """How wide a single case's Wilson interval gets with this many trials: a caution to readers."""
    text = "Intervals are Wilson 95%."
    if n_per_case:
        width = max(hi - lo for lo, hi in (wilson_interval(k, n_per_case) for k in range(n_per_case + 1)))
        text += (f" With {n_per_case} trials per case a single case's interval is up to {width:.2f} wide: "
                 "read single cases as rough, and checkpoints whose intervals overlap as not clearly different.")
    return text
PAPER_ARCHITECTURES = ["Res18/UNet", "Res18/TF", "Res34/TF", "FPN/TF"]  # manifest.architecture_label's


def _fmt(rate: Rate | None) -> str:
    if rate is None:
        return "-"
    lo, hi = rate.interval
    return f"{rate.positives}/{rate.n} = {rate.value:.2f} [{lo:.2f}, {hi:.2f}]"


def _success_dict(rate: Rate | None) -> dict | None:
    return rate.as_dict("success") if rate is not None else None


def _figures(table: VPRTable, checkpoint: str, case: int | None = None) -> dict[str, Any]:
    """The VPR dict of a checkpoint (or one of its cases) with the predicate's rate as ``true_success``."""
    return {**table.vpr(checkpoint, case).as_dict(), "true_success": _success_dict(table.success(checkpoint, case))}


def _success_columns(rate: Rate | None) -> dict[str, Any]:
    """vpr.csv's success columns; empty where a verdict is unknown (hardware)."""
    if rate is None:
        return {"success": "", "success_ci_low": "", "success_ci_high": ""}
    lo, hi = rate.interval
    return {"success": rate.value, "success_ci_low": lo, "success_ci_high": hi}


def _order_key(ckpt: CheckpointInfo, index: int) -> tuple:
    return (ckpt.epoch if ckpt.epoch is not None else -1, index)


def choose_best(table: VPRTable, checkpoints: Sequence[CheckpointInfo]) -> dict[str, Any] | None:
    """Highest VPR wins; among equal VPRs the later epoch (later in the list without epochs)."""
    order = {c.name: i for i, c in enumerate(checkpoints)}
    scored = [c for c in checkpoints if c.name in table.per_checkpoint]
    if not scored:
        return None

    def score(c: CheckpointInfo) -> tuple:
        rate = table.per_checkpoint[c.name]
        return (rate.positives / rate.n, _order_key(c, order[c.name]))

    best = max(scored, key=score)
    top = table.per_checkpoint[best.name].value
    tied = [c.name for c in scored if c.name != best.name and table.per_checkpoint[c.name].value == top]
    if tied:
        note = (f"{best.name} ties with {', '.join(tied)} at VPR {top:.2f}; "
                "the tie is broken by taking the later epoch")
    else:
        note = f"{best.name} has the highest VPR ({top:.2f})"
    return {"checkpoint": best.name, "path": best.path, "epoch": best.epoch,
            **_figures(table, best.name), "tied_with": tied,
            "tie_broken_by_later_epoch": bool(tied), "note": note}


def _link(source: str, target: str) -> None:
    """Point `target` at `source` (a relative symlink, else a copy), atomically."""
    with replaced_atomically(target) as tmp:
        os.remove(tmp)  # os.symlink needs a free name
        try:
            os.symlink(os.path.relpath(os.path.abspath(source), os.path.dirname(os.path.abspath(target))), tmp)
        except OSError:
            shutil.copyfile(source, tmp)


def link_best(best_path: str, eval_dir: str) -> str:
    """Point ``eval_dir/best.ckpt`` at the best checkpoint and ``best.safetensors`` at its policy file."""
    target = os.path.join(eval_dir, "best.ckpt")
    _link(policy_file_path(best_path), policy_file_path(target))
    _link(best_path, target)
    return target


def write_csv(path: str, rows: Sequence[Mapping[str, Any]]) -> None:
    """`rows` as a CSV file with a header (their keys), atomically."""
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else ["empty"])
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, text.getvalue())


def _csv_rows(table: VPRTable, checkpoints: Sequence[CheckpointInfo]) -> list[dict]:
    rows = []
    for ckpt in checkpoints:
        if ckpt.name not in table.per_checkpoint:
            continue
        for case in table.cases:
            rate = table.vpr(ckpt.name, case)
            if rate is not None:
                rows.append({"checkpoint": ckpt.name, "epoch": ckpt.epoch, "case": case, **rate.as_dict(),
                             **_success_columns(table.success(ckpt.name, case))})
        rows.append({"checkpoint": ckpt.name, "epoch": ckpt.epoch, "case": "all",
                     **table.vpr(ckpt.name).as_dict(), **_success_columns(table.success(ckpt.name))})
    return rows


def markdown_table(table: VPRTable, checkpoints: Sequence[CheckpointInfo]) -> str:
    """Checkpoint rows x case columns, each cell 'k/n = vpr [lo, hi]', plus the checkpoint's overall
    and, where the predicate's verdicts are known (sim), its true success rate as a last column."""
    cases = table.cases
    with_success = bool(table.success_per_checkpoint)
    head = "| checkpoint | epoch | " + " | ".join(f"case {c}" for c in cases) + " | all cases |"
    lines = [head + (f" {TRUE_SUCCESS} |" if with_success else ""), "|" + "---|" * (len(cases) + 3 + with_success)]
    for ckpt in checkpoints:
        if ckpt.name not in table.per_checkpoint:
            continue
        cells = [_fmt(table.vpr(ckpt.name, c)) for c in cases]
        epoch = "-" if ckpt.epoch is None else str(ckpt.epoch)
        success = f" {_fmt(table.success(ckpt.name))} |" if with_success else ""
        lines.append(f"| {ckpt.name} | {epoch} | " + " | ".join(cells) + f" | **{_fmt(table.vpr(ckpt.name))}** |"
                     + success)
    return "\n".join(lines)


TRIAL_COLUMNS = ("checkpoint", "case", "trial", "arranger", "end", "success", "duration_s", "policy_steps",
                 *COUNT_KEYS, "inference_ms_mean", "inference_ms_max")


def trial_rows(trials: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per trial from the rollouts' summaries, in TRIAL_COLUMNS (missing ones empty)."""
    return [{k: t.get(k, "") for k in TRIAL_COLUMNS} for t in trials]


def trials_markdown(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """report.md's per-trial section: actions sent and dropped, inference time, in a foldable table."""
    if not rows:
        return []
    dropped = sum(int(r["dropped_stale"] or 0) for r in rows)
    lines = ["## What the robot did, per trial", "",
             f"{dropped} actions dropped as stale in {len(rows)} trials (their send time had passed when they "
             "reached the env); superseded = queued but replaced by the next chunk before being sent.", "",
             "<details><summary>per-trial table (also trials.csv)</summary>", "",
             "| " + " | ".join(TRIAL_COLUMNS) + " |", "|" + "---|" * len(TRIAL_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(f"{v:.1f}" if isinstance(v, float) else str(v) for v in r.values()) + " |")
    return lines + ["", "</details>", ""]


def heldout_markdown(table: VPRTable, heldout: VPRTable, chosen: str) -> str:
    """Case rows x the chosen checkpoint's figures: VPR and true success on the sweep trials it was
    chosen on, then on its held-out trials; true-success columns only where the verdicts are known."""
    name = heldout_name(chosen)
    columns = [("VPR, sweep trials (chosen on)", table.vpr, chosen),
               (f"{TRUE_SUCCESS}, sweep trials", table.success, chosen),
               ("VPR, held-out trials", heldout.vpr, name),
               (f"{TRUE_SUCCESS}, held-out trials", heldout.success, name)]
    columns = [(head, rate, n) for head, rate, n in columns if rate(n) is not None]
    lines = ["| cases | " + " | ".join(head for head, _, _ in columns) + " |", "|" + "---|" * (len(columns) + 1)]
    for label, case in [(f"case {c}", c) for c in heldout.cases] + [("all cases", None)]:
        lines.append(f"| {label} | " + " | ".join(_fmt(rate(n, case)) for _, rate, n in columns) + " |")
    return "\n".join(lines)


def heldout_section(table: VPRTable, heldout: VPRTable, chosen: str) -> list[str]:
    """report.md's section on the chosen checkpoint's held-out re-evaluation."""
    n = heldout.vpr(heldout_name(chosen)).n
    return ["## Held-out re-evaluation of the chosen checkpoint", "",
            f"{chosen} was chosen for the highest VPR on the sweep's trials, so its figures on those trials are "
            "biased upwards by the choice (the best of several noisy estimates tends to be an overestimate). "
            f"It was evaluated again on {n} new trials over the same cases, with seeds no sweep trial used; "
            "those figures are not biased by the choice.", "", heldout_markdown(table, heldout, chosen), ""]


def heldout_summary(table: VPRTable, heldout: VPRTable, chosen: str) -> dict[str, Any]:
    """summary.json's ``best_heldout``: the held-out figures, each with the sweep's figures as ``sweep``."""
    name = heldout_name(chosen)
    return {"checkpoint": name, "chosen": chosen, **_figures(heldout, name), "sweep": _figures(table, chosen),
            "per_case": [{"case": case, **_figures(heldout, name, case), "sweep": _figures(table, chosen, case)}
                         for case in heldout.cases]}


def _check_heldout(heldout: VPRTable, best: Mapping[str, Any] | None) -> str:
    """The chosen checkpoint's name, after checking the held-out results are of it."""
    if best is None:
        raise ValueError(f"held-out results of {heldout.checkpoints} given, but the sweep chose no checkpoint")
    expected = heldout_name(best["checkpoint"])
    if heldout.checkpoints != [expected]:
        raise ValueError(f"held-out results are of {heldout.checkpoints}, expected exactly [{expected!r}] "
                         "(the checkpoint the sweep chose)")
    return best["checkpoint"]


def plot_vpr(path: str, table: VPRTable, checkpoints: Sequence[CheckpointInfo], best: str | None,
             title: str) -> None:
    """VPR per checkpoint against epoch with Wilson 95% bars, the best one highlighted; beside it (sim)
    the predicate's success rate."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    scored = [c for c in checkpoints if c.name in table.per_checkpoint]
    use_epochs = all(c.epoch is not None for c in scored)
    xs = [c.epoch if use_epochs else i for i, c in enumerate(scored)]
    rates = [table.per_checkpoint[c.name] for c in scored]
    ys = [r.value for r in rates]
    err = [[max(0.0, r.value - r.interval[0]) for r in rates], [max(0.0, r.interval[1] - r.value) for r in rates]]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.errorbar(xs, ys, yerr=err, fmt="o-", capsize=4, label="VPR (Wilson 95%)")
    known = [(x, table.success(c.name).value) for x, c in zip(xs, scored) if table.success(c.name) is not None]
    if known:
        ax.plot(*zip(*known), "s--", color="gray", alpha=0.8, label=f"{TRUE_SUCCESS}: the predicate")
    for x, c in zip(xs, scored):
        if c.name == best:
            ax.plot([x], [table.per_checkpoint[c.name].value], "r*", markersize=16, label=f"best: {c.name}")
    ax.set_xlabel("epoch" if use_epochs else "checkpoint")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if not use_epochs:
        ax.set_xticks(xs, [c.name for c in scored], rotation=30, ha="right")
    ax.set_ylabel("Voting Positive Rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _header(table: VPRTable, info: EvalInfo) -> list[str]:
    """report.md's list of what was evaluated and how."""
    by = f" teleoperated by {', '.join(info.operators)}" if info.operators else ""
    by += f", scenes arranged by {', '.join(info.arrangers)}" if info.arrangers else ""
    lines = [f"- run: `{info.run_dir}` ({info.architecture}, trained on {info.n_demos} demos{by})",
             f"- evaluators ({len(info.evaluators)}): {', '.join(info.evaluators)}; ballot: {info.ballot}",
             "- rule: a trial is positive only if every evaluator votes positive; VPR = positive trials / trials"]
    if table.success_per_checkpoint:
        lines.append(f"- {TRUE_SUCCESS}: trials the task's success predicate judged successful / trials; "
                     "the VPR differs from it where the evaluators err")
    if info.operator_evaluators:
        lines.append(f"- **evaluators who also collected the training data** (allow_operator_evaluators=true): "
                     f"{', '.join(info.operator_evaluators)}; the paper's protocol has others judge")
    if info.operator_arranger:
        lines.append(f"- **the trials' arranger also collected the training data** (allow_operator_evaluators=true): "
                     f"{info.operator_arranger}; the paper's protocol has someone else set the initial conditions")
    if info.evaluated_task:
        lines.append(f"- evaluated on task {info.evaluated_task}'s scenes (the policy was trained on {info.task})")
    if info.layouts:
        lines.append(f"- layouts: case_seed {info.layouts['case_seed']} "
                     f"(training used {info.layouts['training_case_seed']})")
    return lines + [f"- trials per case: {info.n_trials}; policy: {info.policy}",
                    f"- {small_sample_note(info.n_trials)}"]


def _best_line(best: Mapping[str, Any]) -> str:
    success = best["true_success"]
    beside = (f"; {TRUE_SUCCESS} {success['success']:.2f} [{success['ci_low']:.2f}, {success['ci_high']:.2f}]"
              if success else "")
    return (f"**Best checkpoint: {best['checkpoint']}** "
            f"(VPR {best['vpr']:.2f} [{best['ci_low']:.2f}, {best['ci_high']:.2f}], n={best['n']}{beside}); "
            f"{best['note']}. Linked as `best.ckpt` (its policy file as `best.safetensors`).")


def write_report(eval_dir: str, table: VPRTable, checkpoints: Sequence[CheckpointInfo],
                 info: EvalInfo, heldout: VPRTable | None = None,
                 trials: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """Write the eval dir's report files; returns the JSON summary (also saved).

    ``heldout``: the chosen checkpoint's held-out trials (``run_heldout``), reported in a section
    and as ``best_heldout`` of their own, never among the checkpoints the best is chosen from.
    ``trials``: each complete trial's rollout summary (with checkpoint, case and trial), for the
    per-trial table.
    """
    os.makedirs(eval_dir, exist_ok=True)
    best = choose_best(table, checkpoints)
    chosen = _check_heldout(heldout, best) if heldout is not None else None
    title = f"{info.task} {info.architecture}: VPR per checkpoint"
    write_csv(os.path.join(eval_dir, "vpr.csv"), _csv_rows(table, checkpoints))
    rows = trial_rows(trials)
    write_csv(os.path.join(eval_dir, "trials.csv"), rows)
    plot_vpr(os.path.join(eval_dir, "vpr_vs_epoch.png"), table, checkpoints,
             best["checkpoint"] if best else None, title)
    if best is not None:
        best["link"] = link_best(best["path"], eval_dir)
    lines = [f"# Evaluation: {title}", "", *_header(table, info), "", markdown_table(table, checkpoints), ""]
    if table.overall is not None:
        beside = f"; {TRUE_SUCCESS}: {_fmt(table.success_overall)}" if table.success_overall else ""
        lines.append(f"All checkpoints together: {_fmt(table.overall)}{beside}")
    if best is not None:
        lines += ["", _best_line(best)]
    lines += ["", "![VPR against epoch](vpr_vs_epoch.png)", ""]
    if chosen is not None:
        lines += heldout_section(table, heldout, chosen)
    lines += trials_markdown(rows)
    write_atomically(os.path.join(eval_dir, "report.md"), "\n".join(lines))
    summary = {"kind": SUMMARY_KIND, **asdict(info), "best": best,
               "overall": table.overall.as_dict() if table.overall else None,
               "overall_true_success": _success_dict(table.success_overall),
               "checkpoints": [{"checkpoint": c.name, "epoch": c.epoch, "path": c.path, **_figures(table, c.name)}
                               for c in checkpoints if c.name in table.per_checkpoint]}
    if chosen is not None:
        summary["best_heldout"] = heldout_summary(table, heldout, chosen)
    write_json_atomically(os.path.join(eval_dir, "summary.json"), summary, indent=2, default=str)
    return summary


# ---- many runs: the paper's Table I --------------------------------------------------------------
def gather_summaries(root: str) -> list[dict[str, Any]]:
    """Every evaluation summary below ``root`` (files named summary.json of our kind)."""
    found = []
    for path in sorted(glob.glob(os.path.join(root, "**", "summary.json"), recursive=True)):
        try:
            with open(path) as f:
                summary = json.load(f)
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: not a readable JSON evaluation summary ({err})") from err
        if isinstance(summary, dict) and summary.get("kind") == SUMMARY_KIND and summary.get("best"):
            found.append({**summary, "summary_path": path})
    return found


def table1(summaries: Sequence[Mapping[str, Any]], by_operator: bool = False) -> list[dict[str, Any]]:
    """One entry per (task, demo count, architecture): the best-checkpoint VPR of its best run.

    Several evaluations of the same cell (reruns, or evaluations of several runs): the one
    with the highest best-checkpoint VPR is shown, and ``n_evaluations`` says how many it was
    chosen from. ``by_operator``: cells split by who teleoperated the training demonstrations too
    (runs trained on one operator's data, `dataset.filters={operator: [alice]}`, compare the
    operators' data quality as the paper does).
    """
    cells: dict[tuple, list] = {}
    for s in summaries:
        who = ("+".join(s.get("operators") or ["unknown"]),) if by_operator else ()
        cells.setdefault((str(s.get("task")), s.get("n_demos"), *who, str(s.get("architecture"))), []).append(s)
    entries = []
    for (task, demos, *who, arch), runs in cells.items():
        top = max(runs, key=lambda s: (s["best"]["vpr"], s["best"]["n"]))
        b = top["best"]
        entries.append({"task": task, "demo_num": demos, **({"operators": who[0]} if who else {}),
                        "architecture": arch, "vpr": b["vpr"], "ci_low": b["ci_low"], "ci_high": b["ci_high"],
                        "n": b["n"], "n_evaluations": len(runs), "checkpoint": b["checkpoint"],
                        "run_dir": top.get("run_dir")})
    return sorted(entries, key=lambda e: (e["task"], e["demo_num"] or 0, e.get("operators", ""),
                                          _arch_rank(e["architecture"])))


def _arch_rank(arch: str) -> tuple:
    return (PAPER_ARCHITECTURES.index(arch), "") if arch in PAPER_ARCHITECTURES else (len(PAPER_ARCHITECTURES), arch)


def table1_markdown(entries: Sequence[Mapping[str, Any]]) -> str:
    """Task (and demo count, and operators if split) rows x architecture columns, as in the paper's Table I."""
    archs = sorted({e["architecture"] for e in entries}, key=_arch_rank)
    split = any("operators" in e for e in entries)
    rows: dict[tuple, dict[str, str]] = {}
    for e in entries:
        runs = f", best of {e['n_evaluations']} evaluations" if e["n_evaluations"] > 1 else ""
        key = (e["task"], "-" if e["demo_num"] is None else str(e["demo_num"]), *([e["operators"]] if split else []))
        rows.setdefault(key, {})[e["architecture"]] = (
            f"{e['vpr']:.2f} [{e['ci_low']:.2f}, {e['ci_high']:.2f}] (n={e['n']}{runs})")
    header = ["task", "demo num", *(["operators"] if split else []), *archs]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, by_arch in rows.items():
        lines.append("| " + " | ".join([*key, *(by_arch.get(a, "-") for a in archs)]) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m diffusion_framework.eval.report",
                                     description="Gather evaluation summaries into the paper's Table I layout.")
    parser.add_argument("root", help="folder searched recursively for eval summary.json files (e.g. outputs/)")
    parser.add_argument("--out", default=None, help="where table1.md/table1.csv go (default: root)")
    parser.add_argument("--by-operator", action="store_true",
                        help="split the rows by who teleoperated each run's training demonstrations")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.root):
        parser.error(f"{args.root} is not a folder")
    summaries = gather_summaries(args.root)
    if not summaries:
        parser.error(f"no evaluation summary.json found below {args.root}; run eval_real.py first")
    entries = table1(summaries, by_operator=args.by_operator)
    out = args.out or args.root
    os.makedirs(out, exist_ok=True)
    text = (f"# Table I: best-checkpoint VPR per task and architecture ({len(summaries)} evaluations)\n\n"
            + table1_markdown(entries) + f"\n\n{small_sample_note(None)} n = trials of the best checkpoint.\n")
    write_atomically(os.path.join(out, "table1.md"), text)
    write_csv(os.path.join(out, "table1.csv"), entries)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
