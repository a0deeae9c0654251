"""The aiding switch: priorities, hysteresis on the way back, failed sources left at once, timeouts, modes, the
blind time at each switch; and invalid DVL reports never fused."""
import numpy as np
import pytest

from visnav.nav.aiding import (AidingConfig, AidingPolicy, Source, dvl_usable, gps_usable, switch_delays,
                               vision_usable)
from visnav.nav.navigate import navigate
from visnav.nav.synthetic import SensorGrade, matched_config, simulate, transect_motion

CFG = AidingConfig(rise_s=1.0, timeout_s=1.0)


def _run(policy: AidingPolicy, feeds, queries=()) -> dict:
    """Reports of every feed (source, t0, t1, rate_hz, usable or usable(t)) and the queries, in time order;
    returns {query time: active source}."""
    events = [(float(t), 1, src, use) for src, t0, t1, rate, use in feeds for t in np.arange(t0, t1, 1.0 / rate)]
    events += [(float(t), 2, None, None) for t in queries]
    answers = {}
    for t, kind, src, use in sorted(events, key=lambda e: (e[0], e[1])):
        if kind == 1:
            policy.report(src, t, use(t) if callable(use) else use)
        else:
            answers[t] = policy.active(t)
    return answers


def _sources(policy: AidingPolicy) -> list[str]:
    return [s.value for _, s in policy.timeline]


def test_usability_rules():
    assert dvl_usable(True, 5.0, CFG) and dvl_usable(True, None, CFG)
    assert not dvl_usable(False, 5.0, CFG)                       # no bottom lock
    assert not dvl_usable(True, 0.1, CFG)                        # inside the blanking range
    assert not dvl_usable(True, 80.0, CFG)                       # beyond range
    assert gps_usable(True, 0.2, CFG) and not gps_usable(True, 3.0, CFG) and not gps_usable(False, 0.0, CFG)
    assert vision_usable(True, 50, CFG) and not vision_usable(True, 5, CFG) and not vision_usable(False, 500, CFG)


def test_mission_phases_gps_dvl_vision_inertial():
    """Surface with GPS, then DVL, then vision near the seabed, then nothing: the paper's mission."""
    p = AidingPolicy(CFG, "auto")
    a = _run(p, [(Source.GPS, 0, 12, 1, lambda t: t < 10),        # submerged after 10 s: no fix
                 (Source.DVL, 5, 30, 5, lambda t: t < 25),        # valid, then below its minimum range
                 (Source.VISION, 20, 40, 5, lambda t: t < 35)],   # bottom in view, then lost
             queries=[4.0, 12.0, 24.9, 27.0, 40.0])
    assert a[4.0] == Source.GPS and a[12.0] == Source.DVL
    assert a[24.9] == Source.DVL                                  # DVL still preferred while valid
    assert a[27.0] == Source.VISION and a[40.0] == Source.INERTIAL
    assert _sources(p) == ["gps", "dvl", "vision", "inertial"]
    switch = dict((s.value, t) for t, s in p.timeline)
    assert switch["vision"] == pytest.approx(25.0, abs=1e-9)          # at the DVL's first unusable report
    assert switch["dvl"] == pytest.approx(10.0, abs=1e-9)             # at the first fix-less GPS report


def test_no_chattering_near_a_threshold():
    """A DVL whose validity flips every report (altitude noisy around its minimum) must not make the
    switch chatter: it neither takes over nor is dropped for each flip."""
    p = AidingPolicy(CFG, "auto")
    _run(p, [(Source.VISION, 0, 20, 5, True), (Source.DVL, 0, 20, 5, lambda t: round(t * 5) % 2 == 0)])
    assert _sources(p) == ["vision"]                              # vision from the start, never pre-empted


def _dropouts(t: float) -> bool:
    """DVL usable but for 0.3 s at 10 s and 5 s at 15 s."""
    return not (10 <= t < 10.3 or 15 <= t < 20)


def test_a_failed_source_is_left_at_once_and_rise_delays_the_return():
    p = AidingPolicy(CFG, "auto")
    a = _run(p, [(Source.VISION, 0, 30, 5, True), (Source.DVL, 0, 30, 5, _dropouts)],
             queries=[10.0, 10.4, 11.5, 17.0, 20.5, 21.5])
    assert a[10.0] == Source.VISION                               # the DVL's first unusable report
    assert a[10.4] == Source.VISION and a[11.5] == Source.DVL     # back after rise_s of usable reports
    assert a[17.0] == Source.VISION
    assert a[20.5] == Source.VISION                               # valid again for only 0.5 s < rise_s
    assert a[21.5] == Source.DVL


def test_without_a_working_source_the_first_usable_one_is_taken_at_once():
    p = AidingPolicy(CFG, "auto")
    a = _run(p, [(Source.DVL, 0, 30, 5, _dropouts)], queries=[10.1, 10.45])
    assert a[10.1] == Source.INERTIAL and a[10.45] == Source.DVL  # no rise_s when nothing else aids


def test_silence_times_out_after_the_longer_of_timeout_and_report_intervals():
    p = AidingPolicy(CFG, "auto")
    a = _run(p, [(Source.DVL, 0, 5, 5, True)], queries=[5.0, 4.8 + CFG.timeout_s + 0.1])
    assert list(a.values()) == [Source.DVL, Source.INERTIAL]
    slow = AidingPolicy(CFG, "auto")                              # vision at 0.7 Hz: 1.43 s between frames
    a = _run(slow, [(Source.VISION, 0, 20, 0.7, True)], queries=list(np.arange(2.0, 20.0, 0.25)))
    assert set(a.values()) == {Source.VISION} and _sources(slow) == ["vision"]


@pytest.mark.parametrize("mode, expected", [("dvl", ["dvl", "inertial"]),
                                            ("vision", ["inertial", "vision"]), ("none", ["inertial"])])
def test_modes_restrict_sources(mode, expected):
    p = AidingPolicy(CFG, mode)
    _run(p, [(Source.DVL, 0, 10, 5, lambda t: t < 6), (Source.VISION, 0, 10, 5, True)], queries=[10.0])
    assert _sources(p) == expected


def test_invalid_dvl_reports_never_fused():
    """The synthetic DVL sends zero velocity without bottom lock (as the A50 does): none of those may be fused,
    and the vision source takes over instead."""
    run = simulate(transect_motion(length_m=20.0), 20.0, seed=3, sensors=("dvl", "vision", "depth", "mag"))
    res = navigate(run.streams, run.mounts, matched_config(), "auto")
    dvl = run.streams.dvl
    invalid_t = set(np.round(dvl.t_s[~dvl.valid], 6))
    fused = [r for r in res.records if r.kind == "dvl" and r.accepted]
    assert len(invalid_t) > 10 and fused
    assert not invalid_t & set(np.round([r.t_s for r in fused], 6))
    assert res.accepted["dvl"] <= int(dvl.valid.sum())
    assert "vision" in [s for _, s in res.timeline]


def test_a_dvl_gap_is_bridged_by_vision_from_its_next_frame():
    """The DVL out of lock for 20 s, vision at 1 Hz: the switch costs no inertial interval, and the time without
    any fused aid around it is at most one DVL report interval plus one vision frame."""
    grade = SensorGrade(vision_rate_hz=1.0)
    run = simulate(transect_motion(length_m=30.0, low_share=0.0), 20.0, grade, seed=4,
                   sensors=("dvl", "vision", "depth", "mag"), dvl_outages=[(20.3, 40.3)])
    res = navigate(run.streams, run.mounts, matched_config(grade), "auto")
    assert [s for _, s in res.timeline] == ["dvl", "vision", "dvl"]
    assert res.durations_s["inertial"] == 0.0
    switches = switch_delays(res.timeline, res.records)
    to_vision = next(s for s in switches if s["to"] == "vision")
    assert to_vision["last_before"] == "dvl" and to_vision["first_after"] == "vision"
    assert to_vision["blind_s"] <= 1 / grade.dvl_rate_hz + 1 / grade.vision_rate_hz + 1e-6
    back = next(s for s in switches if s["to"] == "dvl")
    assert back["blind_s"] <= 1 / grade.vision_rate_hz + 1e-6    # vision fused until the DVL takes over
