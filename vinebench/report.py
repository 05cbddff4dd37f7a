"""One self-contained HTML page per trial: images inlined as base64, metrics, every cut."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

import numpy as np

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px;color:#222}
h1{font-size:1.4em} h2{font-size:1.1em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em} td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f3f3f3} .ok{color:#17692e;font-weight:600} .bad{color:#a51d1d;font-weight:600}
.imgs{display:flex;flex-wrap:wrap;gap:1em} figure{margin:0} img{max-width:440px;border:1px solid #ccc}
img.wide{max-width:100%} figcaption{font-size:.85em;color:#555} small.key{color:#888;font-family:monospace}
.legend{display:flex;flex-wrap:wrap;gap:.4em 1.4em;font-size:.85em;background:#8a8a8a;color:#fff;padding:.5em .8em;
border-radius:4px;max-width:1340px} .legend span{display:inline-flex;align-items:center;gap:.4em}
.sw{display:inline-block;width:12px;height:12px}
"""

#: Images of a trial folder the report shows, with their captions.
IMAGES = (("before.png", "before pruning"), ("overlay.png", "pruning points and what the arm did (legend above)"),
          ("after.png", "after the trial"), ("robot.png", "the arm at the cut pose of its last cut"))

#: Human-readable names of ``results.json["metrics"]`` keys (the key stays beside it in small print).
METRIC_NAMES = {
    "gt_cuts": "Ground-truth cuts", "cut_success_rate": "Cut success rate",
    "cuts_attempted": "Cuts attempted (executed)", "cuts_succeeded": "Ground-truth cuts made",
    "damaging_cuts": "Damaging cuts", "collisions": "Attempts with a collision over the force limit",
    "unreachable": "Targets refused as unreachable", "refused": "Targets refused", "failures": "Failures by reason",
    "sim_time_s": "Simulated time [s]", "time_per_cut_s": "Simulated time per executed cut [s]",
    "base_travel_m": "Platform travel [m]", "pruning_cuts": "Pruning points planned",
    "max_tracking_error_m": "Largest tracking error at a cut [m]",
    "limit_violations": "Cuts over a limit (torque, joint range, self-collision)",
    "cuts_by_side": "Cuts by side of the row", "cuts_by_tool": "Cuts by tool", "tool_changes": "Tool changes",
    "wall_time_s": "Wall time [s]",
    "pruning.pp_precision": "Pruning-point precision", "pruning.pp_recall": "Pruning-point recall",
    "pruning.pp_median_error_mm": "Pruning-point median error [mm]", "pruning.n_cuts": "Pruning points",
    "pruning.n_gt_cuts": "Ground-truth cuts (pruning)", "pruning.n_matched": "Pruning points matched",
    "pruning.matched_in_window": "Matched pruning points inside the window",
    "pruning.matched_same_type": "Matched pruning points of the same cut type",
}
_UNITS = {"_s": "[s]", "_m": "[m]", "_mm": "[mm]", "_n": "[N]", "_rad": "[rad]", "_deg": "[deg]"}


def metric_name(key: str) -> str:
    """The readable name of a metric key (:data:`METRIC_NAMES`, else the key in words with its unit)."""
    if key in METRIC_NAMES:
        return METRIC_NAMES[key]
    words = key.rsplit(".", 1)[-1]
    unit = ""
    for suffix, u in _UNITS.items():
        if words.endswith(suffix):
            words, unit = words[: -len(suffix)], " " + u
            break
    return words.replace("_", " ").capitalize() + unit


def _img(path: Path, cls: str = "") -> str:
    return _img_bytes(path.read_bytes(), path.name, cls)


def _img_bytes(png: bytes, alt: str, cls: str = "") -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}"{f" class={cls!r}" if cls else ""} src="data:image/png;base64,{data}">'


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (dict, list)):
        return html.escape(json.dumps(v))
    return html.escape("-" if v is None else str(v))


def _table(rows: list[dict[str, Any]], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = []
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            cls = ' class="ok"' if v is True or v == "cut" else ' class="bad"' if v is False or v == "failed" else ""
            cells.append(f"<td{cls}>{_fmt(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _metrics_table(m: dict[str, Any]) -> str:
    counts = ("cuts_by_side", "cuts_by_tool")  # {name: {"executed", "succeeded"}}
    items = [(k, v) for k, v in m.items() if not isinstance(v, dict) or k in ("failures", *counts)]
    items += [(f"pruning.{k}", v) for k, v in m.get("pruning", {}).items() if not isinstance(v, dict)]
    rows = []
    for k, v in items:
        if k in counts:
            v = {name: f"{c['succeeded']} made of {c['executed']} executed" for name, c in v.items()}
        value = (", ".join(f"{r}: {n}" for r, n in v.items()) or "none") if isinstance(v, dict) else v
        cls = " class='bad'" if k == "limit_violations" and v else ""
        rows.append(f"<tr><td title='{html.escape(k)}'>{html.escape(metric_name(k))} <small class='key'>{html.escape(k)}</small></td>"
                    f"<td{cls}>{_fmt(value)}</td></tr>")
    return f"<table><tr><th>metric</th><th>value</th></tr>{''.join(rows)}</table>"


def _rgb(c) -> str:
    return "#%02x%02x%02x" % tuple(int(x) for x in c)


def legend_html() -> str:
    """The overlay's markers (:func:`pruning.overlay.draw_overlay`, :func:`draw_outcomes`) in words."""
    from pruning.overlay import COLOURS, CUT_COLOUR, GT_COLOUR

    def item(swatch: str, text: str) -> str:
        return f"<span>{swatch}{html.escape(text)}</span>"

    masks = [item(f"<i class='sw' style='background:{_rgb(c)}'></i>", f"{name.replace('_', ' ')} (mask, origin-end line)")
             for name, c in COLOURS.items() if name != "node"]
    return "<div class='legend'>" + "".join([
        *masks,
        item(f"<i class='sw' style='background:{_rgb(COLOURS['node'])};border-radius:50%;width:6px;height:6px'></i>", "bud (node)"),
        item(f"<i class='sw' style='border-top:3px solid {_rgb(CUT_COLOUR)};height:0;width:14px'></i>",
             "pruning point of the pipeline (red tick along its angle)"),
        item(f"<i class='sw' style='border:1px solid {_rgb(GT_COLOUR)};border-radius:50%'></i>", "ground-truth cut (white ring)"),
        item(f"<i class='sw' style='background:{_rgb(OK_RGB)};border-radius:50%'></i>", "cut made, its ground-truth cut succeeded"),
        item(f"<i class='sw' style='background:{_rgb(BAD_RGB)};border-radius:50%'></i>", "cut made, no success"),
        item(f"<i class='sw' style='border:2px solid {_rgb(BAD_RGB)}'></i>", "the shear closed on nothing"),
        item(f"<b style='color:{_rgb(REFUSED_RGB)}'>&#x2715;</b>", "target refused"),
    ]) + "</div>"


def cut_rows(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per ground-truth cut: organ, side the arm worked from, tool, outcome, failure reason, attempt, detail."""
    attempts = {a.get("index"): a for a in results.get("execution", [])}
    tool = results.get("tool")
    tool = (tool.get("name") if isinstance(tool, dict) else tool) or "bypass shear (default)"
    rows = []
    for i, g in enumerate(results.get("scoring", {}).get("gt", [])):
        a = attempts.get(g.get("attempt")) or {}
        reason = g.get("reason")
        if reason and g.get("side"):
            reason = f"{reason} ({g['side'].replace('_', ' ')})"
        rows.append({"#": i, "organ": g.get("organ"), "side": a.get("side") or "y < 0 (one side)",
                     "tool": a.get("tool") or tool, "outcome": "cut" if g.get("success") else "failed",
                     "failure reason": reason, "attempt": g.get("attempt"), "detail": g.get("detail")})
    return rows


#: Phase shading of the telemetry plot.
_PHASE_COLOURS = {"base": "#bbbbbb", "to_pre": "#9ecae1", "approach": "#fdd0a2", "close": "#fc9272",
                  "open": "#c7e9c0", "retreat": "#dadaeb", "home": "#eeeeee", "tool_change": "#fee391"}


def telemetry_png(tel) -> bytes:
    """PNG of a :class:`vinebench.telemetry.Telemetry`: tracking error, vine contact force and each joint's
    torque against its limit (ratio, limit at 1) over time, the motion phases shaded."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    t = np.asarray(tel.t_s, float)
    fig = Figure(figsize=(11, 7.5), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    ax_e, ax_f, ax_t = fig.subplots(3, 1, sharex=True)
    ax_e.plot(t, np.asarray(tel.tracking_error_m) * 1000.0, color="#3060c0", lw=1)
    ax_e.set_ylabel("tool tracking error [mm]")
    ax_f.plot(t, tel.contact_force_n, color="#a03020", lw=1)
    ax_f.set_ylabel("vine contact force [N]")
    ratio = np.asarray(tel.torque_ratio, float).reshape(len(t), -1)
    for j, name in enumerate(tel.joints):
        ax_t.plot(t, ratio[:, j], lw=1, label=name)
    ax_t.axhline(1.0, color="red", ls="--", lw=1.2, label="limit")
    ax_t.set_ylim(0.0, max(1.4, 1.05 * float(ratio.max(initial=0.0))))  # the limit always in view, the legend above it
    ax_t.set_ylabel("|tau| / tau limit")
    ax_t.set_xlabel("simulated time [s]")
    ax_t.legend(fontsize=7, ncol=min(8, len(tel.joints) + 1), loc="upper left")
    if len(t):
        dt = tel.every_steps * tel.control_dt_s
        k = 0
        while k < len(t):
            m = k
            while m + 1 < len(t) and tel.phase[m + 1] == tel.phase[k]:
                m += 1
            for ax in (ax_e, ax_f, ax_t):
                ax.axvspan(t[k] - dt, t[m], color=_PHASE_COLOURS.get(tel.phase[k], "#f5f5f5"), alpha=0.5, lw=0)
            k = m + 1
    ax_e.legend(handles=[Patch(color=c, alpha=0.5, label=p) for p, c in _PHASE_COLOURS.items()],
                fontsize=7, ncol=len(_PHASE_COLOURS), loc="upper left")
    for ax in (ax_e, ax_f, ax_t):
        ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def render_report(results: dict[str, Any], folder: Path, images: tuple[tuple[str, str], ...] = IMAGES) -> str:
    """The HTML text of the report for ``results`` (a vinebench.trial/1 dict); images (:data:`IMAGES`) and
    ``telemetry.json`` are read from ``folder``, ``video.mp4`` beside the page is embedded when it is there."""
    from vinebench.telemetry import Telemetry

    m = results.get("metrics", {})
    title = f"vinebench trial: {results.get('source', {}).get('name', 'vine')} (seed {results.get('seed')})"
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    rate = m.get("cut_success_rate")
    parts.append(f"<p>Cut success rate <b>{_fmt(rate)}</b> ({m.get('cuts_succeeded')} of {m.get('gt_cuts')} "
                 f"ground-truth cuts); damaging cuts <b>{m.get('damaging_cuts')}</b>; limit violations "
                 f"<b>{_fmt(m.get('limit_violations'))}</b>; robot {html.escape(str(results.get('robot')))}, "
                 f"perception {html.escape(str(results.get('source', {}).get('perception')))}"
                 + ("; targets: the exact pruning points of the ground truth" if results.get("targets_from") == "ground_truth" else "")
                 + ".</p>")
    figs = [f"<figure>{_img(folder / name)}<figcaption>{html.escape(cap)}</figcaption></figure>"
            for name, cap in images if (folder / name).is_file()]
    parts.append(legend_html() + f"<div class='imgs'>{''.join(figs)}</div>")
    if (folder / "video.mp4").is_file():
        parts.append("<h2>Video</h2><video controls preload='metadata' width='512' src='video.mp4'></video>"
                     "<p><small>video.mp4, beside this page</small></p>")
    parts.append("<h2>Cuts</h2>" + _table(cut_rows(results), ["#", "organ", "side", "tool", "outcome", "failure reason",
                                                              "attempt", "detail"]))
    if (folder / "telemetry.json").is_file():
        tel = Telemetry.read(folder / "telemetry.json")
        parts.append("<h2>Tracking, contact force and joint torques over time</h2><figure>"
                     + _img_bytes(telemetry_png(tel), "telemetry", "wide")
                     + f"<figcaption>one sample every {tel.every_steps} control steps; force and torque: the largest of "
                       "the sample's steps; torque: the controller's demand over the URDF effort limit</figcaption></figure>")
    parts.append("<h2>Metrics</h2>" + _metrics_table(m))
    stages = m.get("stage_wall_time_s", {})
    if stages:
        parts.append("<h2>Wall time per stage (s)</h2>" + _table([{"stage": k, "s": v} for k, v in stages.items()], ["stage", "s"]))
    ex_rows = [{"attempt": a.get("index"), "target organ": (a.get("target") or {}).get("organ"), "status": a.get("status"),
                "reason": a.get("reason"), "cuts": [(c["organ"], round(c["s"], 4), round(c["blade_angle_deg"], 1)) for c in a.get("cuts", [])],
                "peak contact N": max((c.get("peak_force_n", 0.0) for c in a.get("contacts", [])), default=None),
                "peak torque / limit": max(a["peak_torque_ratio"]) if a.get("peak_torque_ratio") else None,
                "joint margin rad": a.get("min_joint_margin_rad"), "self-collision steps": a.get("self_collisions"),
                "sim s": a.get("sim_time_s")}
               for a in results.get("execution", [])]
    parts.append("<h2>Execution (cuts as organ, s m, blade angle deg)</h2>"
                 + _table(ex_rows, ["attempt", "target organ", "status", "reason", "cuts", "peak contact N",
                                    "peak torque / limit", "joint margin rad", "self-collision steps", "sim s"]))
    damaging = results.get("scoring", {}).get("damaging", [])
    if damaging:
        parts.append("<h2>Damaging cuts</h2>" + _table(damaging, ["attempt", "organ", "s", "why"]))
    parts.append("</body></html>\n")
    return "".join(parts)


#: Outcome colours (RGB): cut made with success, cut made that failed, refused target.
OK_RGB, BAD_RGB, REFUSED_RGB = (30, 200, 60), (230, 40, 40), (255, 160, 0)


def draw_outcomes(rgb: np.ndarray, frame, attempts: list[dict], scoring: dict) -> np.ndarray:
    """``rgb`` (e.g. :func:`pruning.overlay.draw_overlay` of the perception view) with what the arm did:
    cuts made (green dots: a ground-truth cut succeeded with them, red: not), attempts that cut
    nothing (red squares), refused targets (orange crosses)."""
    import cv2

    img = np.ascontiguousarray(rgb.copy())

    def px(p) -> tuple[int, int] | None:
        (uv,), (z,) = frame.project(np.asarray(p, float)[None])
        return (int(round(uv[0])), int(round(uv[1]))) if np.isfinite(uv).all() and z > 0 else None

    good = {r["attempt"] for r in scoring.get("gt", []) if r.get("success")}
    for att in attempts:
        if att.get("status") == "refused":
            p = px(att["target"]["point"])
            if p is not None:
                cv2.drawMarker(img, p, REFUSED_RGB, cv2.MARKER_TILTED_CROSS, 10, 2, cv2.LINE_AA)
            continue
        colour = OK_RGB if att["index"] in good else BAD_RGB
        for c in att.get("cuts", []):
            p = px(c["point"])
            if p is not None:
                cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
        if not att.get("cuts"):
            p = px(att["target"]["point"])
            if p is not None:
                cv2.drawMarker(img, p, BAD_RGB, cv2.MARKER_SQUARE, 8, 2, cv2.LINE_AA)
    return img
