"""The interactive 3D view of the fused mesh (OUT/map/mesh.ply): decimated with Open3D's quadric
simplification and drawn by plotly, whose plotly.js the page carries inline."""
from __future__ import annotations

import numpy as np

from visnav.report.inputs import ReportError, Run
from visnav.report.page import Section

MESH = "map/mesh.ply"
MAX_TRIANGLES = 20_000


def decimated(path, max_triangles: int = MAX_TRIANGLES):
    """The mesh at `path` (Open3D TriangleMesh) with at most `max_triangles` triangles."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    if not mesh.has_triangles():
        raise ReportError(f"{path}: no triangles")
    if len(mesh.triangles) > max_triangles:
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=max_triangles)
    return mesh


def mesh_section(run: Run) -> Section:
    """The mesh in world NED shown east, north, up (m) on equal axes, in its vertex colours (else coloured
    by elevation); drag to turn, scroll to zoom."""
    title = "3D model"
    reason = run.absent("map", MESH)
    if reason:
        return Section(title, skipped=reason)
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs

    mesh = decimated(run.path(MESH))
    ned = np.asarray(mesh.vertices)
    triangles = np.asarray(mesh.triangles, dtype=np.int32)
    colour = dict(intensity=-ned[:, 2], colorscale="Viridis", colorbar=dict(title="up (m)"))
    if mesh.has_vertex_colors():
        colour = dict(vertexcolor=[f"rgb({r},{g},{b})" for r, g, b in
                                   (255 * np.asarray(mesh.vertex_colors)).round().astype(int)])
    trace = go.Mesh3d(x=ned[:, 1].round(3), y=ned[:, 0].round(3), z=(-ned[:, 2]).round(3),
                      i=triangles[:, 0], j=triangles[:, 1], k=triangles[:, 2], flatshading=False, **colour)
    span = np.ptp(ned, axis=0)[[1, 0, 2]]
    ratio = dict(zip("xyz", (span / max(span.max(), 1e-9)).tolist()))   # true scale, inside the view's cube
    fig = go.Figure(trace)
    fig.update_layout(height=650, margin=dict(l=0, r=0, t=10, b=0),
                      scene=dict(aspectmode="manual", aspectratio=ratio, xaxis_title="east (m)",
                                 yaxis_title="north (m)", zaxis_title="up (m)",
                                 camera=dict(eye=dict(x=0.6, y=-0.9, z=0.7))))   # from the south-east, above
    div = fig.to_html(full_html=False, include_plotlyjs=False, div_id="mesh3d",
                      config={"displaylogo": False, "responsive": True})
    return Section(title, f"<p>{len(triangles)} triangles (decimated from the fused mesh); drag to turn, "
                          f"scroll to zoom.</p>{div}", scripts=(get_plotlyjs(),))
