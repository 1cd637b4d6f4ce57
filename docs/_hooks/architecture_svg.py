"""The picture of docs/architecture.md: writes docs/architecture.svg (run: python docs/_hooks/architecture_svg.py).

Boxes and arrows are placed by hand below; ``rich`` turns `code` into a monospace span and _{x} into a
subscript. The SVG is plain text, no script, and renders without network or JavaScript.
"""
from pathlib import Path
from html import escape
W, H = 1000, 640
out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" height="{H}" '
       'font-family="Helvetica, Arial, sans-serif" role="img" aria-labelledby="t d">',
       '<title id="t">nnilc_opt data flow: from a configuration to the next trial\'s signal</title>',
       '<desc id="d">A TOML configuration builds the rig model, the law and the schedule; the session runs '
       'each trial on a plant (simulator, logged rig, or serial rig), filters the measured trial, updates '
       'the law (QP or plant inversion), applies the limits and guards, and issues the next learned signal; '
       'at a reference change the effort network seeds the signal.</desc>',
       '<defs><marker id="a" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" orient="auto-start-reverse">'
       '<path d="M0,0 L10,5 L0,10 z" fill="#37474f"/></marker></defs>',
       f'<rect x="0" y="0" width="{W}" height="{H}" rx="12" fill="#ffffff" stroke="#cfd8dc"/>']
STYLE = {"cfg": ("#e8eaf6", "#3f51b5"), "loop": ("#e3f2fd", "#1565c0"), "plant": ("#fff3e0", "#e65100"),
         "law": ("#e8f5e9", "#2e7d32"), "safe": ("#ffebee", "#c62828"), "nn": ("#f3e5f5", "#6a1b9a"),
         "side": ("#f5f5f5", "#616161")}

import re
def rich(text):
    """`code` -> monospace tspan, _{sub} -> subscript tspan (dy down, then back up)."""
    parts, up = [], False
    for tok in re.split(r"(`[^`]+`|_\{[^}]+\})", text):
        if not tok:
            continue
        dy = ' dy="-4"' if up else ""
        up = False
        if tok.startswith("`"):
            parts.append(f'<tspan{dy} font-family="Menlo, Consolas, monospace" font-size="13" fill="#0d47a1">{escape(tok[1:-1])}</tspan>')
        elif tok.startswith("_{"):
            shift = 4 - (4 if dy else 0)
            parts.append(f'<tspan dy="{shift}" font-size="10.5">{escape(tok[2:-1])}</tspan>' if shift else
                         f'<tspan font-size="10.5">{escape(tok[2:-1])}</tspan>')
            up = True
        else:
            parts.append(f'<tspan{dy}>{escape(tok)}</tspan>' if dy else escape(tok))
    return "".join(parts)

def box(x, y, w, h, title, lines, kind):
    fill, stroke = STYLE[kind]
    out.append(f'<rect x="{x}" y="{y}" width="{w}" height="{h}" rx="8" fill="{fill}" stroke="{stroke}" stroke-width="1.6"/>')
    out.append(f'<text x="{x + w / 2}" y="{y + 22}" text-anchor="middle" font-size="16" font-weight="bold" fill="#212121">{escape(title)}</text>')
    for i, ln in enumerate(lines):
        out.append(f'<text x="{x + w / 2}" y="{y + 44 + 18 * i}" text-anchor="middle" font-size="13.5" fill="#37474f">{rich(ln)}</text>')

def arrow(pts, label=None, at=None, dash=False):
    d = "M" + " L".join(f"{x},{y}" for x, y in pts)
    extra = ' stroke-dasharray="6 4"' if dash else ""
    out.append(f'<path d="{d}" fill="none" stroke="#37474f" stroke-width="1.8"{extra} marker-end="url(#a)"/>')
    if label:
        lx, ly = at
        out.append(f'<text x="{lx}" y="{ly}" text-anchor="middle" font-size="12" font-style="italic" fill="#37474f">{rich(label)}</text>')

# row 0: configuration -> built objects -> session
box(30, 24, 250, 92, "Configuration (TOML)", ["`config/`: one typed schema,", "validated before anything runs"], "cfg")
box(350, 24, 300, 92, "Rig model · law · schedule", ["`plant` `friction` `systems`", "`laws/` (prepare once)", "`loop.Schedule`, `filters` settings"], "cfg")
box(720, 24, 250, 92, "Session / trial loop", ["`session.ILCSession`", "`loop.run_campaign`", "begin(r, label) … end(trial)"], "loop")
arrow([(280, 70), (346, 70)], "builds", (313, 62))
arrow([(650, 70), (716, 70)], "runs", (683, 62))
# the trial cycle
box(30, 200, 270, 110, "Plant: one trial j", ["simulator `sim/`", "logged rig `io/` `rig/session_io`", "serial rig `rig/serial/` ↔ `firmware/`"], "plant")
box(365, 200, 270, 110, "Measured trial", ["`signals.Trial`", "r, y (sensor), v requested,", "v applied (saturated)"], "plant")
box(700, 200, 270, 110, "Filter", ["Q-filter `filters`", "Kalman / RTS `estimation/`", "e = r − y_{filtered}"], "law")
box(700, 380, 270, 110, "Law update", ["`laws/`: u_{j+1} = f(u_{j}, e_{j})", "constrained NOILC: QP `qp/`", "plant inversion, NOILC, P/PD, gradient"], "law")
box(365, 380, 270, 110, "Limits and guards", ["QP answer verified against limits", "`session` guards: bounds, divergence,", "`projection` of a seed onto limits"], "safe")
box(30, 380, 270, 110, "Next trial's signal", ["u_{j+1} (CSV + sidecar to a rig)", "predicted command v̂_{j+1}", "state saved atomically"], "safe")
arrow([(300, 255), (361, 255)])
arrow([(635, 255), (696, 255)])
arrow([(835, 310), (835, 376)], "e_{j}", (852, 348))
arrow([(700, 435), (639, 435)])
arrow([(365, 435), (304, 435)])
arrow([(165, 380), (165, 314)], "trial j+1", (205, 352))
arrow([(845, 116), (845, 160), (165, 160), (165, 196)], "issues u_{j} for the reference r_{j}", (500, 152))
# NN seeding
box(365, 540, 270, 80, "NN seeding (new reference)", ["`nn/`: effort network f(r, ṙ)", "(the only torch importer)"], "nn")
arrow([(500, 540), (500, 494)], "seed u for r_{new}", (560, 522))
# side: stability check and sweeps
box(30, 540, 300, 80, "Before running: stability check", ["`stability/`: lifted, frequency, robust", "(`nnilc-opt check`); Monte Carlo `sweep/`"], "side")
box(700, 540, 270, 80, "Measurement and record", ["`benchmarks/` (timing ratios)", "`reproduce` + `studies/` (report)"], "side")
out.append("</svg>")
open(Path(__file__).resolve().parents[1] / "architecture.svg", "w").write("\n".join(out) + "\n")
