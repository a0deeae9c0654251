"""The sections of the dive's products: the synchronisation result (OUT/sync), example disparity maps
(OUT/stereo), the sonar map (OUT/sonar) and the fused model's layers (OUT/map)."""
from __future__ import annotations

import numpy as np

from stereo_rig.core.arrays import load_array
from stereo_rig.core.trajectory import read_tum
from visnav.mapping.layers import SonarGrid, add_scale_bar
from visnav.report.inputs import ReportError, Run, read_json, require
from visnav.report.page import Section, esc, figure_img, png_img, table

SYNC, SONAR_MAP, SONAR_JSON, SONAR_TRACK = "sync/sync.json", "sonar/map.npy", "sonar/map.json", "sonar/trajectory.tum"
LAYERS_PNG, MAP_JSON = "map/layers.png", "map/map.json"
MAX_DISPARITY_MAPS = 4
SYNC_ROWS = (("offset_s", "offset (ms)", 1e3), ("uncertainty_s", "uncertainty (ms)", 1e3),
             ("confidence", "confidence", 1), ("max_offset_s", "largest offset measured (ms)", 1e3),
             ("pairs", "pairs", 1))
ACCEPTANCE_ROWS = (("max_offset_s", "largest acceptable offset (ms)", 1e3), ("shift_px", "image shift (px)", 1),
                   ("max_shift_px", "largest acceptable shift (px)", 1),
                   ("max_speed_m_s", "highest speed meeting the rule (m/s)", 1))


def sync_section(run: Run) -> Section:
    """The measured offset between the cameras, with what sync.json holds of its uncertainty, confidence and
    the one-pixel rule, and the acceptance verdict."""
    title = "Synchronisation"
    reason = run.absent("sync", SYNC)
    if reason:
        return Section(title, skipped=reason)
    path = run.path(SYNC)
    doc = read_json(path)
    require(doc, path, "offset_s", "acceptance")
    acceptance = doc["acceptance"]
    require(acceptance, path, "ok")
    verdict = ('<p class="ok">accepted</p>' if acceptance["ok"] else
               '<p class="failed">rejected: the offset moves the scene by more than the rule allows</p>')
    rows = [[label, scale * values[key]] for values, keys in ((doc, SYNC_ROWS), (acceptance, ACCEPTANCE_ROWS))
            for key, label, scale in keys if isinstance(values.get(key), (int, float))]
    source = f"<p>From {esc(doc['source'])}.</p>" if "source" in doc else ""
    return Section(title, verdict + source + table(["synchronisation", "value"], rows))


def stereo_section(run: Run) -> Section:
    """Up to MAX_DISPARITY_MAPS disparity maps (OUT/stereo/NNNNNN/disparity.npy) on one colour scale in pixels."""
    title = "Dense stereo"
    found = sorted(run.path("stereo").glob("*/disparity.npy"))
    if not found:
        return Section(title, skipped=run.absent("stereo", "stereo/NNNNNN/disparity.npy"))
    picked = [found[k] for k in np.linspace(0, len(found) - 1, min(len(found), MAX_DISPARITY_MAPS)).round().astype(int)]
    maps = [load_array(p) for p in picked]
    for path, d in zip(picked, maps):
        if d.ndim != 2:
            raise ReportError(f"{path}: a disparity map is 2-D, found shape {d.shape}")
    return Section(title, f"<p>{len(picked)} of the {len(found)} pairs run through dense stereo; unmatched "
                          "pixels in grey.</p>" + figure_img(_disparity_figure(picked, maps), "disparity maps"))


def _disparity_figure(paths, maps):
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    valid = np.concatenate([d[np.isfinite(d)] for d in maps])
    lo, hi = np.percentile(valid, [1, 99]) if len(valid) else (0.0, 1.0)
    cmap = colormaps["turbo"].with_extremes(bad="0.6")
    fig = Figure(figsize=(4 * len(maps) + 1, 3.4), layout="constrained")
    axes = fig.subplots(1, len(maps), squeeze=False)[0]
    for ax, path, d in zip(axes, paths, maps):
        image = ax.imshow(np.ma.masked_invalid(d), cmap=cmap, vmin=lo, vmax=max(hi, lo + 1e-3))
        ax.set_title(f"pair {path.parent.name}: {100 * np.isfinite(d).mean():.0f} % matched", fontsize=9)
        ax.set_xlabel("column (px)"), ax.set_ylabel("row (px)")
    fig.colorbar(image, ax=list(axes), label="disparity (px)", shrink=0.9)
    return fig


def sonar_section(run: Run) -> Section:
    """The sonar map (mean echo per cell) on north-up metre axes with a scale bar and the sonar's trajectory."""
    title = "Sonar map"
    reason = run.absent("sonar", SONAR_MAP) or run.absent("sonar", SONAR_JSON)
    if reason:
        return Section(title, skipped=reason)
    grid = SonarGrid.read(run.path(SONAR_JSON).parent)
    doc = read_json(run.path(SONAR_JSON))
    track = read_tum(run.path(SONAR_TRACK)).position_m if run.path(SONAR_TRACK).exists() else None
    rows = [[k, doc[k]] for k in ("scan_lines", "registrations", "closures_accepted", "realtime_factor") if k in doc]
    return Section(title, figure_img(_sonar_figure(grid, track), "sonar map")
                   + table(["sonar mapping", "value"], rows))


def _sonar_figure(grid: SonarGrid, track):
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    echo, cell, n0, e0 = grid.intensity, grid.metres_per_pixel, grid.origin_north_m, grid.origin_east_m
    rows, cols = echo.shape      # cell (row, col) centred at north n0 - row cell, east e0 + col cell
    extent = (e0 - cell / 2, e0 + (cols - 0.5) * cell, n0 - (rows - 0.5) * cell, n0 + cell / 2)
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.add_subplot()
    ax.set_facecolor("0.92")
    seen = np.isfinite(echo)
    top = float(np.percentile(echo[seen], 99.5)) if seen.any() else 1.0   # the stretch of map.png
    image = ax.imshow(np.ma.masked_invalid(echo), extent=extent, origin="upper", interpolation="nearest",
                      cmap=colormaps["inferno"], vmin=0, vmax=max(top, 1e-6))
    if track is not None:
        ax.plot(track[:, 1], track[:, 0], color="tab:cyan", lw=1, label="sonar-mapped trajectory")
        ax.legend(loc="upper left", fontsize="small")
    ax.set(aspect="equal", xlabel="east (m)", ylabel="north (m)", title="sonar map, world NED seen from above")
    add_scale_bar(ax, extent[1] - extent[0])
    fig.colorbar(image, ax=ax, shrink=0.7, label="mean echo strength (of 0..1, stretched to the 99.5th percentile)")
    return fig


def layers_section(run: Run) -> Section:
    """The fused model's layers (layers.png: elevation from stereo, sonar where visibility failed), the source
    covering each span of the dive and the area of each source."""
    title = "Fused model layers"
    reason = run.absent("map", LAYERS_PNG) or run.absent("map", MAP_JSON)
    if reason:
        return Section(title, skipped=reason)
    path = run.path(MAP_JSON)
    doc = read_json(path)
    require(doc, path, "coverage", "low_visibility")
    try:
        t0 = min(span["t_start_s"] for span in doc["coverage"]) if doc["coverage"] else 0.0
        coverage = [[span["source"], span["t_start_s"] - t0, span["t_end_s"] - t0] for span in doc["coverage"]]
    except (KeyError, TypeError):
        raise ReportError(f"{path}: key 'coverage' must be a list of {{source, t_start_s, t_end_s}}") from None
    areas = doc.get("layers", {}).get("areas_m2", {})
    low = len(doc["low_visibility"])
    return Section(title, png_img(run.path(LAYERS_PNG), "fused map layers")
                   + table(["source", "from (s after the first pair)", "to (s)"], coverage)
                   + table(["source", "area (m²)"], [[k, v] for k, v in areas.items()])
                   + f"<p>{low} span{'s' if low != 1 else ''} of low visibility"
                   + (f"; {esc(doc['pairs_fused'])} of {esc(doc['pairs'])} pairs fused" if "pairs" in doc else "")
                   + ".</p>")
