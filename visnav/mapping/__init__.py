"""The fused map of a dive (docs/mapping.md): per-pair depth, pose refinement, fusion in tiles, and its files."""
