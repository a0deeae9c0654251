"""The dive report (visnav.report): a small processed-dive folder written with the project's writers, the page
checked as text, then loaded in a real browser (Debian's chromium, headless): a screenshot that is not
blank, every section's heading in the rendered DOM, no JavaScript error."""
import re
import shutil
import subprocess

import numpy as np
import pytest

from stereo_rig.core.jsonio import write_json
from stereo_rig.core.trajectory import read_tum, write_tum
from visnav.mapping.layers import write_layers
from visnav.mapping.outputs import write_mesh
from visnav.nav.eskf import N_STATES
from visnav.nav.navigate import NavInputError
from visnav.nav.run import read_sigma_csv, run_nav
from visnav.nav.synthetic import simulate, transect_motion, write_dive
from visnav.report import ReportError, write_report
from visnav.report.mesh3d import decimated
from visnav.report.page import table
from visnav.sonar.map_dive import write_map
from visnav.sonar.scan_formation import SonarMap

HEADINGS = ("Stages", "Warnings", "Trajectory", "Position error and 3 sigma", "Synchronisation", "Dense stereo",
            "Sonar map", "Fused model layers", "3D model")
STAGES = [{"name": "sync", "status": "done", "seconds": 0.4, "reason": "", "warnings": []},
          {"name": "stereo", "status": "done", "seconds": 3.2, "reason": "",
           "warnings": ["pair 000004: density 0.12 below 0.5"]},
          {"name": "odometry", "status": "skipped", "seconds": None, "reason": "velocities given", "warnings": []},
          {"name": "nav", "status": "cached", "seconds": 1.1, "reason": None, "warnings": []},
          {"name": "sonar", "status": "done", "seconds": 2.0, "reason": "", "warnings": []},
          {"name": "map", "status": "done", "seconds": 5.5, "reason": "", "warnings": ["5 pairs of low contrast"]}]
EXTERNAL = re.compile(r"<(?:img|script|link|iframe|source)\b[^>]*\b(?:src|href)=[\"'](?!data:|#)")


def seabed_mesh(north_m: float, east_m: float, depth_m: float, cells: int = 40, cell_m: float = 0.05):
    """A rough patch of seabed (Open3D mesh, world NED) of cells x cells squares with vertex colours."""
    import open3d as o3d

    n, e = np.meshgrid(np.arange(cells + 1) * cell_m + north_m, np.arange(cells + 1) * cell_m + east_m, indexing="ij")
    down = depth_m + 0.05 * np.sin(3 * n) * np.cos(2 * e)
    k = np.arange(cells * (cells + 1)).reshape(cells, cells + 1)[:, :-1].ravel()
    triangles = np.concatenate([np.stack([k, k + 1, k + cells + 1], 1),
                                np.stack([k + 1, k + cells + 2, k + cells + 1], 1)])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.stack([n.ravel(), e.ravel(), down.ravel()], 1)),
                                     o3d.utility.Vector3iVector(triangles))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.full((len(mesh.vertices), 3), 0.5))
    mesh.compute_vertex_normals()
    return mesh


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    """OUT of a short synthetic dive: nav through `visnav nav`'s library function, the other stages' files
    written directly; returns (OUT, truth path)."""
    root = tmp_path_factory.mktemp("report")
    out = root / "out"
    dive = write_dive(simulate(transect_motion(length_m=20.0), 20.0, seed=2, sensors=("dvl", "depth", "mag")),
                      root / "dive")
    run_nav(dive, out / "nav/trajectory.tum", report_dir=out / "nav")
    write_json({"offset_s": 0.0021, "offset_frames": 0.06, "uncertainty_s": 0.0004, "confidence": 0.93,
                "acceptance": {"ok": True, "max_offset_s": 0.004}}, out / "sync/sync.json")
    rows, cols = np.mgrid[0:90, 0:120]
    for index in (0, 4, 8):
        disparity = (20 + rows / 10 + index).astype(np.float32)
        disparity[:, :10] = np.nan
        (out / f"stereo/{index:06d}").mkdir(parents=True)
        np.save(out / f"stereo/{index:06d}/disparity.npy", disparity)
    traj = read_tum(out / "nav/trajectory.tum")
    echo = np.where(np.hypot(rows - 45, cols - 60) < 40, (rows % 7) / 7, np.nan).astype(np.float32)
    (out / "sonar").mkdir()
    write_map(out / "sonar", SonarMap(echo, 4.0, -3.0, 0.1))
    write_json({"origin_north_m": 4.0, "origin_east_m": -3.0, "metres_per_pixel": 0.1, "scan_lines": 800},
               out / "sonar/map.json")
    write_tum(out / "sonar/trajectory.tum", traj, source="test: sonar track")
    start = traj.position_m[0]
    mesh = seabed_mesh(start[0], start[1], 20.0)
    write_mesh(mesh, out / "map/mesh.ply")
    layers = write_layers(out / "map", mesh, traj.position_m[:, :2], 0.05)
    t0 = float(traj.t_s[0])
    write_json({"pairs": 9, "pairs_fused": 6, "low_visibility": [[t0 + 4, t0 + 6]], "layers": layers,
                    "coverage": [{"t_start_s": t0, "t_end_s": t0 + 3, "source": "stereo"},
                                 {"t_start_s": t0 + 4, "t_end_s": t0 + 6, "source": "sonar"}]}, out / "map/map.json")
    return out, dive / "truth/trajectory.tum"


@pytest.fixture(scope="module")
def page(processed):
    out, truth = processed
    return write_report(out, STAGES, truth)


def test_the_page_has_every_section_and_needs_no_network(page):
    text = page.read_text()
    assert page.name == "report.html" and page.stat().st_size < 10e6
    for heading in HEADINGS:
        assert f"<h2>{heading}</h2>" in text
    assert "skipped:" not in text                                        # every part is there
    assert EXTERNAL.findall(text) == []                                  # images and scripts inline
    images = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,', text)
    assert len(images) == 7                             # top view, depth, aiding, 3 sigma, disparity, sonar, layers
    assert 'id="mesh3d"' in text and "Plotly.newPlot" in text
    assert "pair 000004: density 0.12 below 0.5" in text and "5 pairs of low contrast" in text
    assert "velocities given" in text                                    # the skipped stage's reason
    assert "against the truth" in text and "accepted" in text
    assert '<td>stereo</td><td>done</td><td class="num">3.2</td>' in text and "12.2 s in all" in text
    assert '<tr><td>largest acceptable offset (ms)</td><td class="num">4</td></tr>' in text


def test_the_page_is_the_same_when_written_again(processed, page):
    first = page.read_bytes()
    assert write_report(processed[0], STAGES, processed[1]).read_bytes() == first


def test_absent_parts_say_skipped_and_why(tmp_path):
    stages = [{"name": "sonar", "status": "skipped", "reason": "the dive has no sonar log"},
              {"name": "map", "status": "failed", "seconds": 3.0, "reason": "fusion: out of memory"}]
    text = write_report(tmp_path, stages).read_text()
    for heading in HEADINGS:
        assert f"<h2>{heading}</h2>" in text
    assert text.count("skipped: the dive has no sonar log") == 1                  # the sonar map
    assert text.count("failed: fusion: out of memory") == 2                       # layers and 3D model
    assert "skipped: nav/trajectory.tum is absent" in text and "skipped: sync/sync.json is absent" in text
    assert "Plotly" not in text and len(text) < 100_000                           # no 3D view, no plotly.js
    assert "No warnings." in text


def test_sync_from_pair_timestamps_shows_the_shift_and_the_verdict(tmp_path):
    write_json({"source": "pair timestamps", "pairs": 17, "offset_s": 0.0, "max_offset_s": 0.003,
                "uncertainty_s": 0.001, "acceptance": {"sync_error_s": 0.003, "shift_px": 1.6, "max_shift_px": 1.0,
                                                       "meets": False, "max_speed_m_s": 0.31, "ok": False}},
               tmp_path / "sync/sync.json")
    text = write_report(tmp_path, []).read_text()
    assert "rejected" in text and "From pair timestamps." in text
    assert '<tr><td>image shift (px)</td><td class="num">1.6</td></tr>' in text
    assert '<tr><td>largest offset measured (ms)</td><td class="num">3</td></tr>' in text
    assert "confidence" not in text                                       # absent keys are not shown


def test_table_cells():
    text = table(["value"], [[1234.56], [0.012345], [True], [7], ["<b>"]])
    cells = re.findall(r"<td[^>]*>([^<]*)</td>", text)
    assert cells == ["1235", "0.0123", "True", "7", "&lt;b&gt;"]


@pytest.mark.parametrize("stages, message", [
    ([{"name": "nav", "status": "ok"}], r"stages\[0\] \(nav\): status 'ok'"),
    ([{"status": "done"}], r"stages\[0\]: key 'name'"),
    ([{"name": "nav", "status": "done", "seconds": -1}], r"stages\[0\] \(nav\): key 'seconds'"),
    ([{"name": "nav", "status": "done"}] * 2, r"stages\[1\] \(nav\): the stage is listed twice"),
])
def test_a_bad_stage_list_names_the_entry_and_key(tmp_path, stages, message):
    with pytest.raises(ReportError, match=message):
        write_report(tmp_path, stages)


def test_a_bad_product_file_names_the_file_and_key(tmp_path):
    write_json({"offset_s": 0.002, "uncertainty_s": 0.001, "confidence": 0.9}, tmp_path / "sync/sync.json")
    with pytest.raises(ReportError, match=r"sync/sync.json: key 'acceptance' is missing"):
        write_report(tmp_path, [])
    (tmp_path / "sync/sync.json").write_text('{"offset_s": 0.002,\n "uncertainty_s": }\n')
    with pytest.raises(ReportError, match=r"sync/sync.json:2: not JSON"):
        write_report(tmp_path, [])
    assert not (tmp_path / "report.html").exists()


def test_sigma_file_reads_back_and_a_bad_row_names_its_line(processed, tmp_path):
    out, _ = processed
    t_s, sigma = read_sigma_csv(out / "nav/trajectory.cov.csv")
    assert np.allclose(t_s, read_tum(out / "nav/trajectory.tum").t_s, rtol=0, atol=1e-6)
    assert sigma.shape == (len(t_s), N_STATES) and np.all(sigma[:, :3] > 0)
    lines = (out / "nav/trajectory.cov.csv").read_text().splitlines()
    lines[4] = lines[4].replace(",", ",x", 1)
    (tmp_path / "bad.cov.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(NavInputError, match=r"bad.cov.csv:5: "):
        read_sigma_csv(tmp_path / "bad.cov.csv")


def test_the_mesh_is_decimated_to_the_limit(processed):
    mesh = decimated(processed[0] / "map/mesh.ply", max_triangles=500)
    assert 300 < len(mesh.triangles) <= 500


CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is absent: scripts/system-deps.sh installs it")


def load_in_chromium(page, folder):
    """Load `page` in headless chromium: (screenshot path, rendered DOM, JavaScript errors it logged)."""
    shot = folder / "screenshot.png"
    done = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={folder / 'p'}",
                           "--enable-logging=stderr", "--v=0", "--window-size=1280,4000", f"--screenshot={shot}",
                           "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=180)
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line]
    errors = [line for line in console if re.search(r'CONSOLE[^]]*\] "(Uncaught|Failed to load)', line)]
    return shot, done.stdout, errors


@needs_chromium
def test_javascript_errors_are_caught(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text("<html><body><h2>x</h2><script>notAFunction();</script></body></html>")
    _, dom, errors = load_in_chromium(page, tmp_path)
    assert "<h2>x</h2>" in dom and len(errors) == 1 and "notAFunction" in errors[0]


@needs_chromium
def test_the_page_renders_in_chromium(page, tmp_path):
    from PIL import Image

    shot, dom, errors = load_in_chromium(page, tmp_path)
    assert errors == []
    for heading in HEADINGS:
        assert f"<h2>{heading}</h2>" in dom
    assert 'class="plot-container' in dom                                 # plotly.js ran and drew the 3D view
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.shape == (4000, 1280, 3)
    assert (pixels.min(axis=2) < 200).mean() > 0.05                         # not blank: figures and text
    assert len(np.unique(pixels.reshape(-1, 3)[::97], axis=0)) > 200      # in colour
