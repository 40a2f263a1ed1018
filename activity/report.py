"""Evaluation report: Markdown + HTML + JSON + PNG figures from a :func:`run_experiments` result.

``write_report(result, out_dir)`` writes

- ``report.json``: the result, every number, the configuration and the seeds;
- ``report.md`` and ``report.html``: the tables, with the figures embedded;
- ``figures/*.png``: confusion matrices (both levels, every model), per-class bars, missing-data
  curves, drop-out curves, unseen-repetition bars, online/offline bars, probability evolution.

All files are written atomically (temporary file + rename).
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from activity import plots
from activity._atomic import atomic_write_json, atomic_write_text

REPORT_FILES = ("report.json", "report.md", "report.html")


def _pct(x: Mapping[str, Any] | float | None, std: bool = True) -> str:
    if isinstance(x, Mapping):
        m, s = x.get("mean"), x.get("std")
        if m is None:
            return "n/a"
        return f"{100 * m:.1f} ± {100 * s:.1f}" if std and s is not None and x.get("n", 1) > 1 else f"{100 * m:.1f}"
    return "n/a" if x is None or x != x else f"{100 * x:.1f}"


def _num(x: Mapping[str, Any] | None, std: bool = True) -> str:
    """A score already in percent (edit, F1)."""
    if not x or x.get("mean") is None:
        return "n/a"
    m, s = x["mean"], x.get("std")
    return f"{m:.1f} ± {s:.1f}" if std and s is not None and x.get("n", 1) > 1 else f"{m:.1f}"


class _Doc:
    """Blocks rendered to both Markdown and HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def img(self, rel: str, alt: str) -> None:
        self.blocks.append(("img", (rel, alt)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self) -> str:
        out = []
        for kind, b in self.blocks:
            if kind == "h":
                out.append("#" * b[0] + " " + b[1])
            elif kind == "p":
                out.append(b)
            elif kind == "table":
                hdr, rows = b
                out.append("| " + " | ".join(hdr) + " |")
                out.append("|" + "|".join("---" for _ in hdr) + "|")
                out += ["| " + " | ".join(r) + " |" for r in rows]
            elif kind == "img":
                out.append(f"![{b[1]}]({b[0]})")
            else:
                out.append("```json\n" + b + "\n```")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        e = html.escape
        out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
               "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #bbb;"
               "padding:2px 6px;font-size:13px;text-align:right}th{background:#eee}"
               "img{max-width:100%}pre{background:#f6f6f6;padding:6px;font-size:11px}</style>"
               "</head><body>"]
        for kind, b in self.blocks:
            if kind == "h":
                out.append(f"<h{b[0]}>{e(b[1])}</h{b[0]}>")
            elif kind == "p":
                out.append(f"<p>{e(b)}</p>")
            elif kind == "table":
                hdr, rows = b
                out.append("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in hdr) + "</tr>")
                out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows]
                out.append("</table>")
            elif kind == "img":
                out.append(f"<p><img src='{e(b[0])}' alt='{e(b[1])}'></p>")
            else:
                out.append(f"<pre>{e(b)}</pre>")
        out.append("</body></html>")
        return "\n".join(out)


_Fig = Callable[[str], Path]  # figure file name -> path to write it to (and records it)


def write_report(result: Mapping[str, Any], out_dir: str | Path,
                 goals: Sequence[Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """Write the report files (see module docstring).

    Parameters
    ----------
    result : dict returned by :func:`activity.experiments.run_experiments`.
    out_dir : folder (created).
    goals : optional goal rows (``goal``, ``value``, ``target``, ``passed``, ``anchor``) to
        tabulate first.

    Returns
    -------
    dict with ``files`` (relative paths written, figures included) and ``figures``.
    """
    out = Path(out_dir)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    corpus = result["corpus"]
    adls, aps = corpus["adls"], corpus["aps"]
    ex = result["experiments"]
    doc = _Doc()
    figs: list[str] = []

    def fig(name: str) -> Path:
        figs.append(f"figures/{name}")
        return figdir / name

    _header(doc, result, goals)
    if "main" in ex:
        _main_section(doc, ex["main"], adls, aps, fig)
    if "missing" in ex:
        _missing_section(doc, ex["missing"], fig)
    if "unseen" in ex:
        _unseen_section(doc, ex["unseen"], fig)
    if "online" in ex:
        _online_section(doc, ex["online"], fig)
    if "evolution" in ex and ex["evolution"]:
        _evolution_section(doc, ex["evolution"], fig)
    if "louo" in ex and "summary" in ex["louo"]:
        _louo_section(doc, ex["louo"])
    doc.h(2, "Configuration")
    doc.code(json.dumps(result["config"], indent=1))
    doc.p(f"Total run time {result.get('timing_s', 0):.1f} s.")
    atomic_write_json(out / "report.json", {**result, "goals": list(goals or [])})
    atomic_write_text(out / "report.md", doc.markdown())
    atomic_write_text(out / "report.html", doc.html("hoi activity evaluation"))
    return {"files": list(REPORT_FILES) + figs, "figures": figs}


def _header(doc: _Doc, result: Mapping[str, Any], goals: Sequence[Mapping[str, Any]] | None) -> None:
    """Title, corpus description and (optionally) the goals table."""
    corpus = result["corpus"]
    adls, aps = corpus["adls"], corpus["aps"]
    doc.h(1, "hoi activity evaluation")
    doc.p(f"Corpus: {corpus['n_sequences']} sequences, {corpus['n_frames']} frames, "
          f"{corpus['n_features']} recorded features"
          f"{' + velocities' if result.get('features', {}).get('velocity') else ''}, "
          f"fps {corpus['fps']}, repetitions {corpus['repetitions']}, "
          f"grammar '{corpus['grammar']}' ({len(adls)} ADLs, {len(aps)} APs); "
          f"corpus fingerprint {result.get('corpus_fingerprint', '?')}. "
          f"Seeds: {result['config']['seeds']}. Accuracies in percent, mean ± std over seeds "
          f"(or folds / random training sets) where more than one run.")
    if goals:
        doc.h(2, "Goals")
        doc.table(["goal", "value", "target", "pass", "thesis anchor"],
                  [[g["goal"], g["value_text"], g["target_text"], "PASS" if g["passed"] else "FAIL",
                    g.get("anchor", "")] for g in goals])


def _main_section(doc: _Doc, m: Mapping[str, Any], adls: Sequence[str], aps: Sequence[str], fig: _Fig) -> None:
    """Main comparison: scores table, per-class tables and bars, confusion matrices."""
    doc.h(2, "Main comparison (half of the repetitions train, half test)")
    rows = []
    for name in m["models"]:
        s = m["summary"][name]
        rows.append([name, _pct(s["adl"]["accuracy"]), _pct(s["ap"]["accuracy"]),
                     _num(s["adl"]["edit"]), _num(s["adl"]["f1@10"]), _num(s["adl"]["f1@25"]),
                     _num(s["adl"]["f1@50"]), _num(s["ap"]["edit"]), _num(s["ap"]["f1@10"]),
                     _num(s["ap"]["f1@25"]), _num(s["ap"]["f1@50"])])
    doc.table(["model", "ADL acc", "AP acc", "ADL edit", "ADL F1@10", "ADL F1@25", "ADL F1@50",
               "AP edit", "AP F1@10", "AP F1@25", "AP F1@50"], rows)
    for lvl, labels in (("adl", adls), ("ap", aps)):
        doc.h(3, f"Per-class accuracy, {lvl.upper()}")
        vals = {n: m["summary"][n][lvl]["per_class_mean"] for n in m["models"]}
        errs = {n: m["summary"][n][lvl]["per_class_std"] for n in m["models"]}
        doc.table(["class"] + list(m["models"]),
                  [[c] + [_pct(vals[n][i], std=False) for n in m["models"]] for i, c in enumerate(labels)])
        plots.plot_per_class(vals, labels, f"per-class {lvl.upper()} accuracy", fig(f"per_class_{lvl}.png"), errs)
        doc.img(f"figures/per_class_{lvl}.png", f"per-class {lvl} accuracy")
    doc.h(3, "Confusion matrices (summed over seeds, rows = true class)")
    for name in m["models"]:
        for lvl, labels in (("adl", adls), ("ap", aps)):
            fn = f"confusion_{name}_{lvl}.png"
            plots.plot_confusion(m["summary"][name][lvl]["confusion_sum"], labels,
                                 f"{name}: {lvl.upper()} confusion", fig(fn))
            doc.img(f"figures/{fn}", f"{name} {lvl} confusion")


def _missing_section(doc: _Doc, mi: Mapping[str, Any], fig: _Fig) -> None:
    """Missing data: accuracy per training rate, and sensor drop-outs at test time."""
    doc.h(2, f"Missing data / small training sets (test at {mi['test_rate_hz']:g} Hz, "
             f"{mi['n_train_sets']} random training sets per rate)")
    hdr = ["training rate (Hz)"] + [f"{n} {lvl.upper()}" for n in mi["models"] for lvl in ("adl", "ap")]
    rows = [[f"{r:g}"] + [_pct(mi["summary"][n][lvl][i]) for n in mi["models"] for lvl in ("adl", "ap")]
            for i, r in enumerate(mi["rates_hz"])]
    rows.append(["full (native)"] + [_pct(mi["full"][n][lvl]) for n in mi["models"] for lvl in ("adl", "ap")])
    doc.table(hdr, rows)
    plots.plot_missing(mi["rates_hz"], mi["summary"], mi["full"], fig("missing_data.png"), mi["test_rate_hz"])
    doc.img("figures/missing_data.png", "missing data curves")
    do = mi["dropout"]
    if do["models"]:
        doc.h(3, f"Sensor drop-outs at test time (NaN blocks of {do['block_s'][0]:g}-{do['block_s'][1]:g} s)")
        hdr = ["frames in blocks (%)"] + [f"{n} {lvl.upper()}" for n in do["models"] for lvl in ("adl", "ap")]
        rows = [[f"{100 * f:g}"] + [_pct(do["models"][n][lvl][i]) for n in do["models"] for lvl in ("adl", "ap")]
                for i, f in enumerate(do["fractions"])]
        doc.table(hdr, rows)
        plots.plot_dropout(do["fractions"], do["models"], fig("dropout.png"))
        doc.img("figures/dropout.png", "drop-out curves")


def _unseen_section(doc: _Doc, un: Mapping[str, Any], fig: _Fig) -> None:
    """Leave one repetition out: per fold and mean."""
    rate = "native rate" if un["rate_hz"] is None else f"{un['rate_hz']:g} Hz"
    doc.h(2, f"Unseen repetition (leave one repetition out, {rate})")
    hdr = ["held out", "seed"] + [f"{n} {lvl.upper()}" for n in un["models"] for lvl in ("adl", "ap")]
    rows = [[str(f["held_out"]), str(f["seed"])]
            + [_pct(f["models"][n][lvl]["accuracy"]) for n in un["models"] for lvl in ("adl", "ap")]
            for f in un["folds"]]
    rows.append(["mean", ""] + [_pct(un["summary"][n][lvl]["accuracy"]) for n in un["models"]
                                for lvl in ("adl", "ap")])
    doc.table(hdr, rows)
    plots.plot_level_bars(un["summary"], fig("unseen.png"), "unseen repetition")
    doc.img("figures/unseen.png", "unseen repetition bars")


def _online_section(doc: _Doc, on: Mapping[str, Any], fig: _Fig) -> None:
    """Forward filtering against Viterbi."""
    doc.h(2, "Online (forward filtering) against offline (Viterbi)")
    rows = [[n] + [_pct(on["summary"][n][lvl][k]) for lvl in ("adl", "ap") for k in ("online", "offline", "gap")]
            + [_num(on["summary"][n]["adl"]["online_edit"]), _num(on["summary"][n]["adl"]["offline_edit"])]
            for n in on["models"]]
    doc.table(["model", "ADL online", "ADL offline", "ADL gap", "AP online", "AP offline", "AP gap",
               "ADL edit online", "ADL edit offline"], rows)
    plots.plot_online(on["summary"], fig("online_offline.png"))
    doc.img("figures/online_offline.png", "online vs offline")


def _louo_section(doc: _Doc, lo: Mapping[str, Any]) -> None:
    """Leave one user out: every model and the per-frame references, offline and online."""
    doc.h(2, "Leave one user out")
    doc.p(f"Each of the users {lo['users']} held out in turn (trained on the others), at "
          f"{lo.get('rate_hz')} Hz; mean ± sd over folds and seeds. References: gradient boosting "
          f"per frame (gb) and the same with a {lo.get('reference_median_s')} s median filter "
          "(gb_median; causal online). Accuracy and edit score in %; F1@k: segment F1 at IoU k %.")
    summ = lo["summary"]
    for mode in ("offline", "online"):
        rows = []
        for n in list(lo["models"]) + list(lo["references"]):
            r = summ[n][mode]
            rows.append([n] + [_pct(r[lvl]["accuracy"]) for lvl in ("adl", "ap")]
                        + [_num(r[lvl][k]) for lvl in ("adl", "ap") for k in ("edit", "f1@10", "f1@25", "f1@50")])
        doc.h(3, mode)
        doc.table(["model", "ADL acc", "AP acc", "ADL edit", "ADL F1@10", "ADL F1@25", "ADL F1@50",
                   "AP edit", "AP F1@10", "AP F1@25", "AP F1@50"], rows)


def _evolution_section(doc: _Doc, ev: Mapping[str, Any], fig: _Fig) -> None:
    """ADL posteriors over concatenated test sequences."""
    doc.h(2, f"Probability evolution ({ev['model']}, sequences: {', '.join(ev['sequences'])})")
    plots.plot_evolution(ev, fig("evolution.png"))
    doc.img("figures/evolution.png", "probability evolution")
