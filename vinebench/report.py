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
figcaption{font-size:.85em;color:#555}
"""


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(path.name)}" src="data:image/png;base64,{data}">'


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
            cls = ' class="ok"' if v is True else ' class="bad"' if v is False else ""
            cells.append(f"<td{cls}>{_fmt(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def render_report(results: dict[str, Any], folder: Path,
                  images: tuple[tuple[str, str], ...] = (("before.png", "before pruning"),
                                                          ("overlay.png", "pruning points"),
                                                          ("after.png", "after the trial"))) -> str:
    """The HTML text of the report for ``results`` (a vinebench.trial/1 dict); images are read from ``folder``."""
    m = results.get("metrics", {})
    title = f"vinebench trial: {results.get('source', {}).get('name', 'vine')} (seed {results.get('seed')})"
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    rate = m.get("cut_success_rate")
    parts.append(f"<p>Cut success rate <b>{_fmt(rate)}</b> ({m.get('cuts_succeeded')} of {m.get('gt_cuts')} "
                 f"ground-truth cuts); damaging cuts <b>{m.get('damaging_cuts')}</b>; robot {html.escape(str(results.get('robot')))}, "
                 f"perception {html.escape(str(results.get('source', {}).get('perception')))}"
                 + ("; targets: the exact pruning points of the ground truth" if results.get("targets_from") == "ground_truth" else "")
                 + ".</p>")
    figs = [f"<figure>{_img(folder / name)}<figcaption>{html.escape(cap)}</figcaption></figure>"
            for name, cap in images if (folder / name).is_file()]
    parts.append(f"<div class='imgs'>{''.join(figs)}</div>")
    flat = [{"metric": k, "value": v} for k, v in m.items() if not isinstance(v, dict)]
    flat += [{"metric": f"pruning.{k}", "value": v} for k, v in m.get("pruning", {}).items() if not isinstance(v, dict)]
    parts.append("<h2>Metrics</h2>" + _table(flat, ["metric", "value"]))
    stages = m.get("stage_wall_time_s", {})
    if stages:
        parts.append("<h2>Wall time per stage (s)</h2>" + _table([{"stage": k, "s": v} for k, v in stages.items()], ["stage", "s"]))
    gt_rows = [{"#": i, "organ": g.get("organ"), "success": g.get("success"), "reason": g.get("reason"),
                "side": g.get("side"), "attempt": g.get("attempt"), "detail": g.get("detail")}
               for i, g in enumerate(results.get("scoring", {}).get("gt", []))]
    parts.append("<h2>Ground-truth cuts</h2>" + _table(gt_rows, ["#", "organ", "success", "reason", "side", "attempt", "detail"]))
    ex_rows = [{"attempt": a.get("index"), "target organ": (a.get("target") or {}).get("organ"), "status": a.get("status"),
                "reason": a.get("reason"), "cuts": [(c["organ"], round(c["s"], 4), round(c["blade_angle_deg"], 1)) for c in a.get("cuts", [])],
                "peak contact N": max((c.get("peak_force_n", 0.0) for c in a.get("contacts", [])), default=None),
                "sim s": a.get("sim_time_s")}
               for a in results.get("execution", [])]
    parts.append("<h2>Execution (cuts as organ, s m, blade angle deg)</h2>"
                 + _table(ex_rows, ["attempt", "target organ", "status", "reason", "cuts", "peak contact N", "sim s"]))
    damaging = results.get("scoring", {}).get("damaging", [])
    if damaging:
        parts.append("<h2>Damaging cuts</h2>" + _table(damaging, ["attempt", "organ", "s", "why"]))
    if (folder / "video.mp4").is_file():
        parts.append("<p>Video of the arm at work: <a href='video.mp4'>video.mp4</a> (beside this page).</p>")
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
