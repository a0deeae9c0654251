"""The short soak of CI: `visnav nav --live` on emulated devices at their real rates for 12 s (benchmarks/soak.py;
`make soak` runs it for 10 minutes): the estimates keep their 10 Hz, the latency stays low, the memory flat."""
import importlib.util
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_short_soak_keeps_rate_latency_and_memory():
    result = _soak_module().soak(12.0, window_s=3.0)
    windows = result["windows"][1:-1]                 # the first holds the start, the last the end of the streams
    assert len(windows) >= 2
    assert all(8.5 <= w["estimates_per_s"] <= 11.5 for w in windows), windows
    assert all(w["latency_p95_ms"] < 100.0 for w in windows), windows
    rss = np.array([w["rss_mb"] for w in windows])
    assert rss.max() - rss.min() < 3.0, rss
