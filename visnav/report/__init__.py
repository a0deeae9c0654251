"""OUT/report.html: one self-contained page of a processed dive, what a survey team shows.

It reads the output folder of `visnav process` (OUT/sync, stereo, nav, sonar, map) and the manifest's stage
list, and writes one HTML file that needs no network: every image a base64 PNG data URI, every script
(plotly.js for the 3D view) inline. Sections, in order: stages (time per stage), warnings, trajectory (top view
and depth profile coloured by aiding source, truth in grey), position error and 3 sigma, synchronisation,
dense stereo (disparity maps), sonar map, fused model layers, 3D model (the decimated mesh). A section whose
files are absent says "skipped: reason" (the stage's own reason when it was skipped or failed); a stage is
known by the name of its output folder (sync, stereo, odometry, nav, sonar, map). The page is the same bytes
for the same outputs (no time stamp, fixed element ids), so a resumed run's equals an uninterrupted one's.
"""
from __future__ import annotations

from pathlib import Path

from stereo_rig.core.files import write_text_atomic
from stereo_rig.core.trajectory import read_tum
from visnav.report.inputs import ReportError, Run, check_stages
from visnav.report.mesh3d import mesh_section
from visnav.report.navigation import trajectory_section, uncertainty_section
from visnav.report.page import render
from visnav.report.products import layers_section, sonar_section, stereo_section, sync_section
from visnav.report.stages import stages_section, warnings_section

SECTIONS = (stages_section, warnings_section, trajectory_section, uncertainty_section, sync_section,
            stereo_section, sonar_section, layers_section, mesh_section)

__all__ = ["ReportError", "write_report"]


def write_report(out_dir: Path, stages: list[dict], truth: Path | None = None, name: str | None = None) -> Path:
    """Write OUT/report.html from the outputs under `out_dir`, the stage list of its manifest
    ({"name", "status" (done|cached|skipped|failed), "seconds", "reason", "warnings"}) and the true trajectory
    (TUM, world NED) when known, titled with the dive's `name` (default: the folder's); returns the page's path."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ReportError(f"{out_dir}: not a folder")
    run = Run(out_dir, check_stages(stages), None if truth is None else read_tum(truth))
    sections = [section(run) for section in SECTIONS]
    return write_text_atomic(out_dir / "report.html", render(f"Dive report: {name or out_dir.name}", sections))
