"""Self-contained HTML from a meshcat scene, with a legend overlay (colour scale, p_max mark).

``vis.static_html()`` asks the (local) meshcat server for the scene tree and returns one HTML page:
meshcat's JS bundle (three.js included) inlined in a ``<script>``, and every drawing command as a
base64 ``data:`` URL. The file opens from disk with no server. :func:`write_html` adds a fixed
legend (HTML/CSS, no images, no fonts fetched) and refuses to write a page that references anything
over the network (:func:`external_references`).
"""
from __future__ import annotations

import html as _html
import re
from pathlib import Path

from fastron_ompl.viz import colors

_EXTERNAL = re.compile(r"""(?:\bsrc|\bhref)\s*=\s*["']?\s*(?:https?:)?//|@import|url\(\s*["']?(?:https?:)?//|"""
                       r"""fetch\(\s*["'](?:https?:)?//""", re.IGNORECASE)


def external_references(page: str) -> list[str]:
    """Snippets of ``page`` that would load something over the network: ``src``/``href`` to
    ``http(s)://`` or ``//``, CSS ``@import``/``url(//...)``, ``fetch`` of a URL (the drawing
    commands are ``fetch("data:...")``). Empty: self-contained. (The inlined bundle also holds the
    live viewer's ``new WebSocket(...)`` in ``connect()``, which a static page never calls.)"""
    return [page[max(0, m.start() - 40): m.end() + 40] for m in _EXTERNAL.finditer(page)]


def legend_html(p_max: float | None, title: str = "", lines=(), items=(), prob_label: str = "P(collision)") -> str:
    """An overlay ``<div>``: title, text lines, a vertical colour bar with ticks and the p_max mark,
    and colour swatches ``items`` as ``(css colour, label)``."""
    esc = _html.escape
    parts = ['<div id="fastron-legend" style="position:fixed;left:12px;top:12px;z-index:10;'
             'background:rgba(255,255,255,0.88);color:#111;font:13px/1.35 sans-serif;padding:10px 12px;'
             'border-radius:6px;min-width:250px;max-width:360px;box-shadow:0 1px 4px rgba(0,0,0,0.3)">']
    if title:
        parts.append(f'<div style="font-weight:bold;font-size:14px;margin-bottom:4px">{esc(title)}</div>')
    for ln in lines:
        parts.append(f"<div>{esc(str(ln))}</div>")
    if p_max is not None:
        stops = ", ".join(f"{c} {100 * (1 - f):.1f}%" for f, c in reversed(colors.colorbar_stops(p_max)))
        h = 160
        ticks = sorted({0.0, p_max / 2, p_max, 0.25, 0.5, 1.0})
        parts.append(f'<div style="margin-top:8px;font-weight:bold">{esc(prob_label)}</div>')
        parts.append(f'<div style="position:relative;height:{h}px;margin:6px 0 4px 0">')
        parts.append(f'<div id="fastron-colorbar" style="position:absolute;left:0;top:0;width:18px;height:{h}px;'
                     f'background:linear-gradient(to bottom, {stops});border:1px solid #333"></div>')
        for p in ticks:
            y = (1 - colors.bar_position(p, p_max)) * h
            is_pm = abs(p - p_max) < 1e-12
            label = f"p_max = {p:g}" if is_pm else f"{p:g}"
            style = "font-weight:bold;" if is_pm else ""
            line_w = 30 if is_pm else 6
            parts.append(f'<div style="position:absolute;left:{0 if is_pm else 19}px;top:{y - 1:.1f}px;width:{line_w}px;'
                         f'height:{3 if is_pm else 1}px;background:#000"></div>')
            parts.append(f'<div style="position:absolute;left:34px;top:{y - 9:.1f}px;{style}white-space:nowrap">'
                         f'{esc(label)}{" &mdash; rejected above" if is_pm else ""}</div>')
        parts.append("</div>")
    if items:
        parts.append('<div style="margin-top:6px">')
        for css, label in items:
            parts.append(f'<div><span style="display:inline-block;width:12px;height:12px;background:{css};'
                         f'border:1px solid #333;margin-right:6px;vertical-align:-1px"></span>{esc(label)}</div>')
        parts.append("</div>")
    parts.append("</div>")
    return "".join(parts)


def default_items(tracks: bool = False, static: bool = True, moving: bool = True) -> list[tuple[str, str]]:
    """Legend swatches: the robot, the kinds of obstacle drawn (``static``, ``moving``) and, with
    ``tracks``, the tracker's observations, estimates and predicted horizon."""
    out = [(colors.to_css(colors.ROBOT_RGBA), "robot (collision geometry)")]
    if static:
        out.append((colors.to_css(colors.OBSTACLE_RGBA), "static obstacle"))
    if moving:
        out.append((colors.to_css(colors.MOVING_RGBA), "moving obstacle"))
    if tracks:
        out += [(colors.to_css(colors.OBSERVATION_RGB), "observations"),
                (colors.to_css(colors.ESTIMATE_RGB), "filtered estimate"),
                (colors.to_css(colors.PREDICTION_RGBA), "predicted horizon, 2-sigma")]
    return out


def add_overlay(page: str, overlay: str, title: str | None = None) -> str:
    if title:
        page = page.replace("<title>MeshCat</title>", f"<title>{_html.escape(title)}</title>", 1)
    i = page.rfind("</body>")
    if i < 0:
        raise ValueError("meshcat static HTML without </body>")
    return page[:i] + overlay + page[i:]


def write_html(vis, out, overlay: str = "", title: str | None = None) -> Path:
    """Write ``vis.static_html()`` plus ``overlay`` to ``out``; raise if the page is not self-contained."""
    page = add_overlay(vis.static_html(), overlay, title)
    bad = external_references(page)
    if bad:
        raise RuntimeError(f"static HTML references the network: {bad[:3]}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page, encoding="utf-8")
    return out
