"""Aided inertial navigation (docs/navigation.md): `strapdown` mechanisation, the 24-state `eskf`, the
measurement models of `updates`, the `aiding` switch, `navigate` (batch and incremental), `run` (dive folders
and pool runs to TUM + side files), `report`, `evaluate` (against truth), `live` (devices in, MAVLink out) and
`synthetic` (runs with exact truth for tests and benchmarks)."""
