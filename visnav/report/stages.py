"""The run's sections: time per stage and every warning, from the manifest's stage list."""
from __future__ import annotations

from visnav.report.inputs import Run
from visnav.report.page import Section, esc, table


def stages_section(run: Run) -> Section:
    """Each stage's status, time and reason, and the total time."""
    rows = [[s["name"], s["status"], s.get("seconds") if s.get("seconds") is not None else "", s.get("reason") or ""]
            for s in run.stages.values()]
    total = sum(s.get("seconds") or 0.0 for s in run.stages.values())
    if not rows:
        return Section("Stages", skipped="skipped: no stage was listed")
    return Section("Stages", table(["stage", "status", "time (s)", "reason"], rows)
                   + f"<p>{len(rows)} stages, {total:.1f} s in all.</p>")


def warnings_section(run: Run) -> Section:
    """Every warning of every stage, in stage order."""
    items = [f"<li><b>{esc(s['name'])}</b>: {esc(w)}</li>" for s in run.stages.values() for w in s.get("warnings", [])]
    return Section("Warnings", f'<ul class="warnings">{"".join(items)}</ul>' if items else "<p>No warnings.</p>")
