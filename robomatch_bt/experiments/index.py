"""``docs/results.md``: every measured table of the results folder on one page, Table V's two tasks
side by side with the paper's ordering beside ours (also as ``table5.json`` and ``table5.png``),
each table's own Markdown and plot, and the discussion a person wrote for it
(``<table>_<task>.discussion.md``, kept across reruns).

Written again after every ``robomatch experiment`` run from the JSON reports that exist, so the
page never shows a figure that is not in a report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hardware.atomic_file import write_json_atomic, write_text_atomic
from robomatch_bt.experiments import paper
from robomatch_bt.experiments.methods import METHODS

TABLE_ORDER = ("table5_transfer_cube", "table5_insertion", "table3_clean_trash", "table3_deliver_tool")
DISCUSSION_SUFFIX = ".discussion.md"


def index_path(results: Path) -> Path:
    """The page for a results folder: ``docs/results`` -> ``docs/results.md``."""
    return results.with_suffix(".md")


def load_tables(results: Path) -> dict[str, dict[str, Any]]:
    """``<table>_<task>`` -> its report, for the tables ``robomatch experiment`` wrote there."""
    tables: dict[str, dict[str, Any]] = {}
    for path in sorted(results.glob("table*_*.json")):
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(summary, dict) and summary.get("table") in METHODS and summary.get("rows") is not None:
            tables[path.stem] = summary
    return tables


def _cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return "not run"
    lo, hi = row["ci95"]
    return f"{row['successes']}/{row['n']} = {100 * row['rate']:.0f}% ({100 * lo:.0f}-{100 * hi:.0f})"


def ordering(rates: dict[str, float], intervals: dict[str, tuple[float, float]] | None = None) -> str:
    """Methods from best to worst, ties joined by ``=`` (``PVE-DP > DP + quat = DP``). With
    ``intervals`` (measured rates' 95% intervals) a higher rate whose interval overlaps the next one's
    is joined by ``≳``: ``>`` then means the intervals are apart."""
    labels = {m.key: m.label for m in METHODS["table5"]}
    ranked = sorted(rates.items(), key=lambda kv: -kv[1])
    text = ""
    for i, (key, rate) in enumerate(ranked):
        if i:
            above = ranked[i - 1][0]
            if abs(rate - ranked[i - 1][1]) < 1e-9:
                text += " = "
            elif intervals is not None and intervals[above][0] <= intervals[key][1]:
                text += " ≳ "
            else:
                text += " > "
        text += labels.get(key, key)
    return text


ORDERING_LEGEND = "(ours: `>` the Wilson 95% intervals are apart, `≳` higher but they overlap, `=` the same count)"


def _aggregated_keys(tables: dict[str, dict[str, Any]]) -> list[str]:
    """The aggregated rows (``<method>+agg<R>``) any Table V report holds, in the table's method order."""
    keys = {r["method"]: r.get("base") for s in tables.values() if s["table"] == "table5" for r in s["rows"]}
    order = [m.key for m in METHODS["table5"]]
    return sorted((k for k, b in keys.items() if b), key=lambda k: (order.index(keys[k]), k))


def _orderings(rows: dict[str, dict[str, Any]], task: str) -> list[str]:
    """The task's ordering of the behaviour-cloned methods beside the paper's, and (where measured)
    that of the same methods after aggregation."""
    lines: list[str] = []
    measured = [r for r in rows.values() if r.get("rate") is not None]
    bc = {r["method"]: r["rate"] for r in measured if not r.get("base")}
    ci = {r["method"]: (r["ci95"][0], r["ci95"][1]) for r in measured if not r.get("base")}
    if bc:
        theirs = {k: v / 100 for k, v in paper.TABLE5[task].items() if k in bc}
        ours = ordering(bc, ci)
        lines.append(f"- {task}, ordering ours: {ours}; the paper's (same methods): {ordering(theirs)}.")
    agg = {r["base"]: r["rate"] for r in measured if r.get("base")}
    agg_ci = {r["base"]: (r["ci95"][0], r["ci95"][1]) for r in measured if r.get("base")}
    if agg:
        lines.append(f"- {task}, after aggregation: {ordering(agg, agg_ci)}.")
    return lines


def table5_side_by_side(tables: dict[str, dict[str, Any]]) -> list[str]:
    """Table V as the paper prints it: one row per method, both tasks, ours beside the paper's
    (aggregated rows below, the paper's column showing the architecture's behaviour-cloned figure)."""
    tasks = list(paper.TABLE5)
    rows = {t: {r["method"]: r for r in tables[f"table5_{t}"]["rows"]} for t in tasks if f"table5_{t}" in tables}
    if not rows:
        return []
    head = " | ".join(f"{t} (ours, Wilson 95%) | {t} (paper)" for t in tasks)
    lines = ["## Table V, both tasks", "", f"| method | {head} |", "| --- |" + " --- | --- |" * len(tasks)]
    for m in METHODS["table5"]:
        cells = [f"{_cell(rows.get(t, {}).get(m.key))} | {paper.TABLE5[t][m.key]:g}%" for t in tasks]
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    for key in _aggregated_keys(tables):
        found = [rows.get(t, {}).get(key) for t in tasks]
        label = next(r["label"] for r in found if r is not None)
        base = next(r["base"] for r in found if r is not None)
        cells = [f"{_cell(r)} | ({paper.TABLE5[t][base]:g}%)" for t, r in zip(tasks, found, strict=True)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    for t in tasks:
        lines += _orderings(rows.get(t, {}), t)
    lines.append(f"- {ORDERING_LEGEND}")
    budgets = [f"{t}: {_budget(tables[f'table5_{t}'])}" for t in tasks if f"table5_{t}" in tables]
    lines += ["", "Budgets (each task's table below has the rest): " + "; ".join(budgets) + "."]
    lines.append("")
    return lines


def _budget(summary: dict[str, Any]) -> str:
    """A table's budget in a few words: demonstrations, steps per skill, aggregation rounds."""
    b = summary.get("budget", {})
    rounds = b.get("aggregation_rounds") or 0
    text = f"{b.get('demos')} demonstrations, {b.get('steps_per_skill')} steps per skill"
    return text + (f", {rounds} aggregation rounds" if rounds else "")


def table5_combined(tables: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """Table V over both tasks (``<results>/table5.json``): per method and task ours and the paper's,
    and each task's ordering; None until one task is measured."""
    measured = {t: tables[f"table5_{t}"] for t in paper.TABLE5 if f"table5_{t}" in tables}
    if not measured:
        return None
    rows = []
    keys = [(m.key, m.label) for m in METHODS["table5"]]
    for key in _aggregated_keys(measured_tables := {f"table5_{t}": s for t, s in measured.items()}):
        found = next(r for s in measured_tables.values() for r in s["rows"] if r["method"] == key)
        keys.append((key, found["label"]))
    for key, label in keys:
        per_task: dict[str, Any] = {}
        for t, summary in measured.items():
            r = next((r for r in summary["rows"] if r["method"] == key), None)
            if r is not None:
                keep = ("successes", "n", "rate", "ci95")
                base = r.get("base") or key  # an aggregated row: the architecture's figure in the paper
                per_task[t] = {**{k: r[k] for k in keep}, "paper": paper.TABLE5[t][base] / 100}
        rows.append({"method": key, "label": label, "tasks": per_task})
    order: dict[str, dict[str, str]] = {}
    for t, summary in measured.items():
        ours = {r["method"]: r["rate"] for r in summary["rows"] if not r.get("base")}
        theirs = {k: v / 100 for k, v in paper.TABLE5[t].items() if k in ours}
        order[t] = {"ours": ordering(ours), "paper": ordering(theirs)}
        agg = {r["base"]: r["rate"] for r in summary["rows"] if r.get("base")}
        if agg:
            order[t]["ours_aggregated"] = ordering(agg)
    return {
        "format_version": 1,
        "table": "table5",
        "tasks": list(measured),
        "rows": rows,
        "ordering": order,
        "budgets": {t: s["budget"] for t, s in measured.items()},
        "sources": {t: f"table5_{t}.json" for t in measured},
    }


def plot_table5(combined: dict[str, Any], path: Path) -> Path:
    """Grouped bars: per method, each task's success (Wilson 95%) and the paper's as a hatched bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = combined["tasks"]
    rows = combined["rows"]
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 3.6), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        xs = range(len(rows))
        ours = [r["tasks"].get(t) for r in rows]
        rate = [o["rate"] if o else 0.0 for o in ours]
        err = [
            [o["rate"] - o["ci95"][0] if o else 0.0 for o in ours],
            [o["ci95"][1] - o["rate"] if o else 0.0 for o in ours],
        ]
        ax.bar([x - 0.2 for x in xs], rate, 0.4, yerr=err, capsize=4, color="#4c72b0", label="ours (Wilson 95%)")
        ax.bar(
            [x + 0.2 for x in xs],
            [paper.TABLE5[t][r["method"].split("+agg")[0]] / 100 for r in rows],
            0.4,
            color="#bbbbbb",
            hatch="//",
            label="paper",
        )
        for x, o in zip(xs, ours, strict=True):
            if o is None:
                ax.text(x - 0.2, 0.02, "not run", rotation=90, fontsize=7, ha="center", va="bottom")
        ax.set_xticks(list(xs), [r["label"] for r in rows], rotation=15, ha="right")
        ax.set_ylim(-0.03, 1.05)
        ax.set_title(f"{t}, N={combined['budgets'][t]['n_seeds']}", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][0].set_ylabel("whole-task success")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Table V in simulation: the PVE-DP ablation", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _demote(markdown: str) -> str:
    """A table's page as a section of this one (its headings one level down)."""
    return "\n".join("#" + line if line.startswith("#") else line for line in markdown.splitlines())


def render(results: Path, tables: dict[str, dict[str, Any]]) -> str:
    from robomatch_bt.experiments.report import markdown

    rel = results.name
    lines = [
        "# Results: the paper's tables in simulation",
        "",
        "Measured by `robomatch experiment table5 | table3` on this repository's simulator (the budget, machine",
        "and wall time are under each table); every figure comes from the JSON report beside it in",
        f"`{rel}/`. Written again by each `robomatch experiment` run; a table's discussion lives in",
        f"`{rel}/<table>_<task>{DISCUSSION_SUFFIX}`.",
        "",
    ]
    if not tables:
        lines += ["No table has been measured yet: run `robomatch experiment table5 --task transfer_cube`.", ""]
    lines += table5_side_by_side(tables)
    if any(n.startswith("table5_") for n in tables):
        lines += [f"![Table V]({rel}/table5.png)", ""]
    names = sorted(tables, key=lambda n: (TABLE_ORDER.index(n) if n in TABLE_ORDER else len(TABLE_ORDER), n))
    for name in names:
        lines += [_demote(markdown(tables[name])), f"![{name}]({rel}/{name}.png)", ""]
        discussion = results / f"{name}{DISCUSSION_SUFFIX}"
        if discussion.is_file():
            lines += [_demote(discussion.read_text().strip()), ""]
    return "\n".join(lines).rstrip() + "\n"


def write_index(results: Path) -> Path:
    """Write ``index_path(results)`` from the reports in ``results``; returns its path."""
    tables = load_tables(results)
    combined = table5_combined(tables)
    if combined is not None:
        write_json_atomic(results / "table5.json", combined)
        plot_table5(combined, results / "table5.png")
    return write_text_atomic(index_path(results), render(results, tables))
