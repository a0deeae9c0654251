"""Settings of `visnav map` (configs/map.toml), one typed section each."""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from pathlib import Path

from recon.tsdf import TsdfConfig
from recon.visibility import VisibilityConfig
from visnav.mapping.colmap_refine import ColmapSettings
from stereo_rig.core.config import ConfigError, field, load_section, positive, read_toml
from stereo_rig.core.config_files import configs_dir

DEFAULT_CONFIG = configs_dir() / "map.toml"


@dataclass(frozen=True)
class StereoSettings:
    """Dense stereo per pair. window_radius 0 picks, per pair, the smallest correlation window whose predicted
    disparity noise is at most target_sigma_px (recon.visibility.window_radius_for; pixels of the full-size
    image, whatever the pyramid level matched at), up to max_window_radius."""
    window_radius: int = field(0, lambda v: 0 <= v <= 7, "0 (auto) to 7 px")
    target_sigma_px: float = field(0.1, positive)
    min_window_radius: int = field(2, lambda v: 1 <= v <= 7, "1 to 7 px")
    max_window_radius: int = field(4, lambda v: 1 <= v <= 7, "1 to 7 px")
    min_density: float = field(0.05, lambda v: 0 <= v < 1, "in [0, 1)")
    # match at the coarsest pyramid level whose pixel covers at most a voxel, up to this level (0: full size)
    max_pyramid_level: int = field(0, lambda v: 0 <= v <= 4, "0 to 4")
    # the stereo's interpolation of weakly localised pixels (recon/interpolate.py). Off: the map fuses many views,
    # whose TSDF averages those pixels' noise, while the interpolated smooth surfaces over featureless seabed
    # tighten the registrations' information and move a true trajectory by 3-4 mm (under 2 mm without)
    interpolate_weak: bool = False

    def validate(self, where: str):
        if self.min_window_radius > self.max_window_radius:
            raise ConfigError(f"{where}.min_window_radius: {self.min_window_radius} exceeds max_window_radius")


@dataclass(frozen=True)
class PoolingSettings:
    """Depth pooled to one sample per voxel footprint (recon.depth.pool_depth)."""
    enabled: bool = True
    min_window: int = field(3, lambda v: v >= 1 and v % 2 == 1, "odd, >= 1")
    min_valid: float = field(0.5, lambda v: 0 < v <= 1, "in (0, 1]")
    max_spread: float = field(0.005, lambda v: v > 0, "positive (share of the depth)")
    # samples this close (in pooled samples) to a depth step of more than edge_jump_voxels are dropped
    edge_radius: int = field(0, lambda v: v >= 0, "non-negative (0: off)")
    edge_jump_voxels: float = field(8.0, positive)


@dataclass(frozen=True)
class RefineSettings:
    """Pose refinement by registration against the model (visnav/mapping/refine.py)."""
    # relative-motion uncertainty of the trajectory between two pairs: a share of the distance travelled and a
    # floor (m), rotation deg per metre travelled and a floor (deg)
    trajectory_sigma_share: float = field(0.02, positive)
    trajectory_sigma_floor_m: float = field(0.002, positive)
    trajectory_sigma_deg_per_m: float = field(1.0, positive)
    trajectory_sigma_floor_deg: float = field(0.05, positive)
    stride: int = field(2, lambda v: v >= 1, ">= 1")                        # depth samples used: every n-th
    model_voxels: float = field(2.0, lambda v: v >= 1, ">= 1")              # model points: one per n voxels
    min_overlap: float = field(0.2, lambda v: 0 < v <= 1, "in (0, 1]")     # share of a pair's box
    max_model_pairs: int = field(3, lambda v: v >= 1, ">= 1")              # most overlapping pairs in a model
    icp_max_distance_voxels: float = field(3.0, positive)
    icp_iterations: int = field(30, lambda v: v >= 1, ">= 1")
    min_fitness: float = field(0.3, lambda v: 0 < v <= 1, "in (0, 1]")
    min_overlap_points: int = field(500, lambda v: v >= 10, ">= 10")
    # registration residual floor (m): the model's own error, so that many points do not claim sub-mm poses
    sigma_floor_m: float = field(0.003, positive)
    # correspondences that count as independent in a registration's information (neighbours share windows)
    max_independent_samples: int = field(200, lambda v: v >= 1, ">= 1")
    loop_huber_k: float = field(1.345, positive)
    loop_levels: int = field(3, lambda v: 1 <= v <= 6, "1 to 6")          # coarse-to-fine levels of a closure
    loop_every: int = field(3, lambda v: v >= 1, ">= 1")                  # closures tried every n-th pair
    loop_min_fitness: float = field(0.1, lambda v: 0 < v <= 1, "in (0, 1]")
    gate_chi2: float = field(22.46, positive)   # chi-square, 6 dof: 22.46 is p = 0.001


@dataclass(frozen=True)
class TileSettings:
    """Fusion in square tiles of the seabed (recon/tiles.py): the side (m) and the overlap of neighbouring
    tiles in truncation bands (at least 2; the default 6 leaves each tile a margin of the band plus a block
    at the default 4-voxel band and 8-voxel blocks)."""
    size_m: float = field(2.0, lambda v: 0.1 <= v <= 1000, "metres in [0.1, 1000]")
    overlap_bands: float = field(6.0, lambda v: v >= 2, ">= 2 (twice the truncation band at least)")

    def margin_m(self, fusion: TsdfConfig) -> float:
        """The margin fused around each tile's core (m): half the overlap."""
        return 0.5 * self.overlap_bands * fusion.trunc_voxels * fusion.voxel_m


@dataclass(frozen=True)
class LayersSettings:
    """The raster product (layers.tif, layers.png): cell size in metres."""
    cell_m: float = field(0.05, lambda v: 0.005 <= v <= 10, "metres in [0.005, 10]")


@dataclass(frozen=True)
class MapConfig:
    stereo: StereoSettings = dc_field(default_factory=StereoSettings)
    visibility: VisibilityConfig = dc_field(default_factory=VisibilityConfig)
    pooling: PoolingSettings = dc_field(default_factory=PoolingSettings)
    fusion: TsdfConfig = dc_field(default_factory=TsdfConfig)
    refine: RefineSettings = dc_field(default_factory=RefineSettings)
    tiles: TileSettings = dc_field(default_factory=TileSettings)
    layers: LayersSettings = dc_field(default_factory=LayersSettings)
    colmap: ColmapSettings = dc_field(default_factory=ColmapSettings)


SECTIONS = {"stereo": StereoSettings, "visibility": VisibilityConfig, "pooling": PoolingSettings,
            "fusion": TsdfConfig, "refine": RefineSettings, "tiles": TileSettings, "layers": LayersSettings, "colmap": ColmapSettings}


def load_map_config(path: str | Path | None = None) -> MapConfig:
    """Settings from `path` (default configs/map.toml)."""
    path = Path(path or DEFAULT_CONFIG)
    doc = read_toml(path)
    unknown = sorted(set(doc) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (known: {', '.join(SECTIONS)})")
    return MapConfig(**{name: load_section(kind, doc.get(name), f"{path}: [{name}]")
                        for name, kind in SECTIONS.items()})
