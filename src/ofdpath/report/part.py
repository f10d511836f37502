"""The report of a whole part planned in several setups or patches: ``patches.png`` (the
faces in the colour of their patch) and ``report.html`` (each setup's placement and program,
its patches with links to their own reports, the whole part's verification)."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from ofdpath.report.plot_patches import PATCH_COLOURS


def _where(out: Any):
    if hasattr(out, "path"):
        return out.path
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    return lambda name: d / name


def write_part_report(pp, out: Any) -> Path:
    """Write ``patches.png`` and ``report.html`` of the :class:`ofdpath.plan.setups.PartPlan`
    ``pp`` into ``out`` (a staging area or a directory); returns the report's path."""
    from ofdpath.report.plot_patches import plot_patches

    where = _where(out)
    patches, labels = [], []
    for s in pp.setups:
        for k, p in enumerate(s.patches):
            patches.append(p.faces)
            labels.append(f"setup {s.index} patch {k + 1}")
    png = plot_patches(pp.part.V, pp.part.F, where("patches.png"), patches=patches, labels=labels,
                       unreached=pp.unreached, excluded=pp.selection.excluded,
                       title=f"{pp.part.name}: {len(pp.setups)} setup(s), {len(patches)} patch(es)")
    s = pp.part_summary()
    e = html.escape
    rows = []
    k = 0
    for st in s["setups"]:
        rows.append(f"<h2>Setup {st['id']}</h2><p>The part {e(st['placement'])}. Program "
                    f"<a href='{e(st['program'])}'>{e(st['program'])}</a>, "
                    f"{st['time_s']:.1f} s on LinuxCNC 2.9's planner (our model), "
                    f"{st['faces']} faces, {st['area_mm2']:.0f} mm&sup2;.</p>")
        rows.append("<table><tr><th>patch</th><th>faces</th><th>area mm&sup2;</th><th>strategy"
                    "</th><th>axis</th><th>time s</th><th>scallop ok</th><th>max gouge mm</th>"
                    "<th>report</th></tr>")
        for p in st["patches"]:
            colour = PATCH_COLOURS[k % len(PATCH_COLOURS)]
            k += 1
            v = p["verify"] or {}
            ok = f"{100 * v['scallop_ok_fraction']:.2f} %" if v else "-"
            g = f"{v['max_gouge_mm']:.4f}" if v else "-"
            link = f"setup{st['id']}/patch{p['id']}/report.html"
            rows.append(f"<tr><td><span style='background:{colour}'>&nbsp;&nbsp;&nbsp;</span> "
                        f"{p['id']}</td><td>{p['faces']}</td><td>{p['area_mm2']:.0f}</td>"
                        f"<td>{e(p['strategy'])}</td><td>{e(p['axis_mode'])}</td>"
                        f"<td>{p['time_s']:.1f}</td><td>{ok}</td><td>{g}</td>"
                        f"<td><a href='{link}'>{link}</a></td></tr>")
        rows.append("</table>")
    v = s["verify"]
    if v:
        rows.append("<h2>The whole part</h2><p>Every sample of the finished faces simulated "
                    "against every setup's program in its own placement: "
                    f"{100 * v['scallop_ok_fraction']:.2f} % of the judged samples within h "
                    f"({v['judged_samples'] if 'judged_samples' in v else v['samples']} samples), "
                    f"max gouge {v['max_gouge_mm']:.4f} mm, {v['rapid_contacts']} rapid contacts, "
                    f"reachable share {100 * v.get('reachable_share', 1.0):.2f} % of the area to "
                    f"finish: {'passes' if v['passed'] else 'misses a bar of SPEC 5'}.</p>")
    un = s["unreached"]
    rows.append(f"<p>No setup reaches {un['faces']} faces ({un['area_mm2']:.1f} mm&sup2;, "
                f"{100 * un['share']:.2f} % of the area to finish). Selection: "
                f"{e(s['selection']['how'])}; {s['selection']['excluded_faces']} faces declared "
                "as fixture.</p>")
    for n in s["notes"]:
        rows.append(f"<p class='note'>{e(n)}</p>")
    img = base64.b64encode(Path(png).read_bytes()).decode()
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>ofdpath plan: "
            f"{e(pp.part.name)}</title><style>body{{font-family:sans-serif;max-width:70em;"
            "margin:1em auto}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;"
            "padding:2px 6px}}</style></head><body>"
            f"<h1>ofdpath plan: {e(pp.part.name)}</h1>"
            f"<img alt='patches' style='max-width:100%' src='data:image/png;base64,{img}'>"
            + "".join(rows) + "</body></html>\n")
    path = where("report.html")
    Path(path).write_text(page)
    return Path(path)
