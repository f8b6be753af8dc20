"""``report.md`` and ``report.html``: the paper's claims next to our numbers, the figures, the differences.

One list of blocks (headings, paragraphs, tables, images) is rendered twice: as Markdown (the
figures linked beside it) and as one self-contained HTML page (the figures inline, base64).
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadcascade.paper.spec import solvers
from quadcascade.paper.suite import FIGURES, MEASURED, STAGES, Claim, Settings


@dataclass(frozen=True)
class Block:
    kind: str  #: "h1", "h2", "p", "list", "table", "image"
    content: Any


def _yes(holds: str | None) -> str:
    return "—" if holds is None else holds if holds == "yes" else f"**{holds}**"


def comparison(claims: Sequence[Claim]) -> Block:
    """The comparison table: figure, claim, the paper's number, ours, the setting, the reading, whether it holds."""
    rows = [[c.figure, c.claim, c.paper, c.ours, c.setting, c.reading, _yes(c.holds)] for c in claims]
    return Block("table", (["", "claim", "paper", "ours", "setting", "reading", "holds here"], rows))


def _table2(n: dict[str, Any]) -> list[Block]:
    out = []
    for solver, v in n["solvers"].items():
        st, ci = v[MEASURED]["solve_ms"], v[MEASURED].get("ci95", {})
        rows = [[k, *(("n/a" if st[k][q] is None else f"{st[k][q]:.3f}" + _interval(ci.get(k, {}).get(q)))
                      for q in ("median", "q1", "q3", "min", "max")),
                 str(st[k]["n"]), " / ".join(f"{x:.3f}" for x in n["paper_ms"][k].values())] for k in STAGES]
        out += [Block("p", f"Solvers **{solver}** (position + attitude), {n['runs']} runs per controller "
                      "(median, Q1, Q3: [the bootstrap 95 % interval over the repetitions]):"),
                Block("table", (["ms", "median", "Q1", "Q3", "min", "max", "n", "paper: median / Q1 / Q3 / min / max"],
                                rows))]
    return out


def _interval(lohi: Any) -> str:
    return "" if not lohi or None in lohi else f" [{lohi[0]:.3f}, {lohi[1]:.3f}]"


def _verdicts(numbers: dict[str, dict[str, Any]]) -> Block:
    rows = []
    for name, n in numbers.items():
        vs = {name: n["verdicts"]} if "verdicts" in n else {f"{name} ({solver})": v["verdicts"]
                                                             for solver, v in n["solvers"].items()}
        for label, v in vs.items():
            not_ok = ", ".join(f"{k} {c}" for k, c in v["not_ok"].items()) or "0"
            rows.append([label, str(v["ok"]), not_ok, str(v["failed"])])
    return Block("table", (["figure", "runs ok", "not ok (most severe reason)", "failed (no outcome)"], rows))


def differences(s: Settings) -> list[str]:
    """Every reading the comparisons depend on, and what of the paper we do not reproduce."""
    p = s.config.position
    return [
        "**The disturbance σ.** Eq. 13 puts σ on the covariance's diagonal and the text gives σ = 0.001 rad/s "
        "(Fig. 5) and 1e-4 rad/s² (Fig. 8); drawn afresh every 1 ms plant step, noise of that size does nothing "
        "measurable. We read σ as the standard deviation in rad/s² of the angular-acceleration disturbance and "
        f"sweep values that matter (Fig. 5, 6, 8 and our figures at σ_mc = {s.sigma_mc:g}, Fig. 7 over "
        f"{', '.join(f'{v:g}' for v in s.sigmas)}). Our σ is therefore not the paper's: Fig. 7's ratio follows "
        "the grid we chose, and the report also finds the σ at which our monolithic MSE rises over its "
        "disturbance-free value as much as the paper's does (180 → 380 cm², ×2.11) and judges \"about half\" "
        "there too.",
        "**The MSE.** Eq. 12 over all samples and the three axes (our `mse_cm2`) is a third of the mean squared "
        "distance (`sq_dist_cm2`); the paper's 179 / 180 cm² for the step agree with the latter, so the paper most "
        "likely summed the axes. Both are given for Fig. 3 and 9; the distributions use `mse_cm2`. The ratios "
        "(cascade against monolithic, one σ or h_p against another) do not depend on the choice.",
        "**The step** is taken at t = 1 s (1 m along +y) and is **previewed**: the position stage sees the future "
        "set points over its horizon (docs/conventions.md, Scenarios), so it starts moving before t = 1 s. "
        "Without preview (`quadcascade sim --scenario step --no-preview`) the 5 s step scores 571.3 cm² instead "
        "of 56.6 (eq. 12 over 3 axes; mean squared distance 1714 vs. 169.8 cm²). The paper's 179 / 180 cm² "
        "match the previewed step's mean squared distance, so we read its step as previewed; its text does not "
        "say.",
        f"**The solvers.** Every figure flies the configured solvers, **{solvers(s.config)}** (position + "
        "attitude); with Table 1's defaults that is the real-time iteration (one SQP step per sample, "
        "`sqp_rti`) for the position stage, not the paper's IPOPT, and the compiled DAQP RTI for the attitude "
        "stage, not qpOASES. Only Table 2 flies the paper's solvers too (its solver sets: "
        f"{', '.join(label for label, _ in s.table2_configs)}). The RTI's trajectories agree with IPOPT's to "
        "within 1 % MSE on the clean step and rectangle (tests/test_sqp_rti.py); `--solver ipopt` flies the "
        "whole suite with IPOPT.",
        f"**Seeds.** Fig. 5, 7 and 8 fly {s.seeds} seeds per Monte-Carlo point (the paper: 50 trajectories); "
        "the first 30 of a 50-seed suite keep every paired comparison's size, with the 50-seed ratio inside "
        "its interval (docs/paper.md, `python -m quadcascade.paper.precision`); `--seeds 50` flies the paper's "
        f"count. Our figures fly {s.ours_seeds} seeds per point.",
        f"**Fig. 8's horizon.** N_p is scaled with h_p to keep the configured horizon N_p h_p = "
        f"{p.N * p.h:g} s (N_p = round({p.N * p.h:g} s / h_p)); the paper does not say whether it kept N_p or "
        "the horizon.",
        "**Effect sizes.** A comparison of two controllers (or of two σ or h_p) is paired by seed: the median "
        "of the per-seed MSE ratios with a bootstrap 95 % interval (2000 resamples, seeded: the report is "
        "deterministic), how many seeds lean which way, the median difference and Wilcoxon's signed-rank p "
        "(exact). A claim of direction holds where the ratio is at least *small* (interval above 1, median at "
        "least 1.01), \"distinctly\" where the interval lies above 1.10, \"about half\" where the ratio lies "
        "within 1.6-2.5 (the paper's 2.05 inside); `partly` says where it holds and where not. "
        f"With {s.seeds} seeds per point the smallest possible p is "
        f"{2 * 0.5 ** s.seeds:.2g}.",
        "**Fig. 4 is not reproduced.** The paper shows a visible, non-zero difference p_mono − p_casc (below "
        "1.5 cm); ours is about 1e-6 cm, solver tolerance: without a disturbance the attitude stage, "
        "whose reference is the position stage's own prediction resampled (eq. 8), returns the position "
        "stage's controls, so the two controllers fly the same trajectory. The paper's difference must come "
        "from what its simulation did and ours does not (a computation delay, another integrator or resampling, "
        "IPOPT's tolerance); it does not say, so we cannot tell which.",
        "**The rectangle's timing** is not given in the paper; ours (1 m/s per edge, docs/conventions.md) is one "
        "reading, so the paper's 251.01 cm² is not comparable with our number -- only that the tracking is stable.",
        "**Table 2** was measured on another machine with IPOPT / MUMPS from Python 3.6; ours are this machine's "
        "times, with every worker of the suite sharing its cores (the figures' runs fly at the same time), so the "
        "absolute numbers and their tails are not the paper's. The comparisons that carry over are the ratios. "
        f"We fly {s.table2_runs} repetitions per controller and solver set (the paper: 200) and state the "
        "quartiles and the ratio with bootstrap 95 % intervals over the repetitions (docs/paper.md, \"The "
        "suite's cost\"); they cover the sampling of the repetitions, not the machine's load changing meanwhile.",
        "**Fig. 6's position-stage torques** are the first control of each position solution. The run does not "
        "keep them; they are recomputed by replaying the position stage on the run's own states (docs/paper.md).",
        "**No computation delay** in process: the position stage's solution is applied at the tick of the state it "
        "was computed from (docs/conventions.md, Time); the paper does not say how its simulation handled it. "
        "Our latency figure shows what a delay between the stages does.",
    ]


def blocks(s: Settings, names: Sequence[str], numbers: dict[str, dict[str, Any]], claims: Sequence[Claim],
           files: dict[str, Path], run_line: str) -> list[Block]:
    """The report's content, in order."""
    out = [Block("h1", "quadcascade: the paper reproduced"),
           Block("p", f"Suite **{s.suite}** ({', '.join(names)}). {run_line} Settings: " +
                 ", ".join(f"{k} = {v}" for k, v in s.to_dict().items()) + "."),
           Block("p", "Readings refer to the sections of `docs/conventions.md` and `docs/paper.md`. "
                 "“holds here” tests the claim as stated in its row against our numbers (effect sizes paired by "
                 "seed, see “Where we differ”): yes, no, or partly (where it holds and where not); “—” where the paper "
                 "states nothing testable."),
           Block("h2", "The paper's claims and our numbers"), comparison(claims),
           Block("h2", "Where we differ and why"), Block("list", differences(s)),
           Block("h2", "Verdicts"),
           Block("p", "Every run is judged (docs/verdicts.md); a run that is not ok is data for its figure, a "
                 "failed run (it raised, or the cluster lost it) has no numbers."), _verdicts(numbers)]
    for name in names:
        fig = FIGURES[name]
        if fig.text is not None and not any(FIGURES[n].text for n in names[:names.index(name)]):
            out += [Block("h2", "What the paper did not measure (ours)"),
                    Block("p", "Figures of ours, on the same suite and store; no claim of the paper is tested here.")]
        out.append(Block("h2", fig.title))
        if name == "table2":
            out += _table2(numbers[name])
        if fig.text is not None:
            out.append(Block("p", fig.text(s, numbers[name])))
        if name in files:
            out.append(Block("image", (files[name], FIGURES[name].title)))
    return out


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(bs: Sequence[Block]) -> str:
    lines: list[str] = []
    for b in bs:
        if b.kind == "h1":
            lines += [f"# {b.content}", ""]
        elif b.kind == "h2":
            lines += [f"## {b.content}", ""]
        elif b.kind == "p":
            lines += [b.content, ""]
        elif b.kind == "list":
            lines += [f"- {item}" for item in b.content] + [""]
        elif b.kind == "table":
            head, rows = b.content
            lines += ["| " + " | ".join(map(_md_cell, head)) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(map(_md_cell, r)) + " |" for r in rows] + [""]
        elif b.kind == "image":
            path, title = b.content
            lines += [f"![{title}]({path.name})", ""]
    return "\n".join(lines)


def _inline(text: str) -> str:
    """Markdown's **bold** and `code` in escaped HTML."""
    parts = html.escape(text).split("**")
    text = "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
    parts = text.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def to_html(bs: Sequence[Block]) -> str:
    body: list[str] = []
    for b in bs:
        if b.kind in ("h1", "h2"):
            body.append(f"<{b.kind}>{_inline(b.content)}</{b.kind}>")
        elif b.kind == "p":
            body.append(f"<p>{_inline(b.content)}</p>")
        elif b.kind == "list":
            body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.content) + "</ul>")
        elif b.kind == "table":
            head, rows = b.content
            body.append("<table><tr>" + "".join(f"<th>{_inline(h)}</th>" for h in head) + "</tr>"
                        + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rows)
                        + "</table>")
        elif b.kind == "image":
            path, title = b.content
            data = base64.b64encode(path.read_bytes()).decode()
            body.append(f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{data}">'
                        f"<figcaption>{html.escape(title)}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:80em;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.3em;vertical-align:top;"
             "font-size:90%}img{max-width:100%}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>quadcascade: the paper reproduced</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write(out: Path, bs: Sequence[Block]) -> list[Path]:
    """``report.md`` and ``report.html`` into ``out``."""
    md, page = out / "report.md", out / "report.html"
    md.write_text(to_markdown(bs))
    page.write_text(to_html(bs))
    return [md, page]
