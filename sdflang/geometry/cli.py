"""The geometry commands of sdfc: mesh, voxelize, slice and measure (spec/geometry.md)."""

from __future__ import annotations


def add_parsers(sub) -> None:
    from . import mesh_cli, volume_cli

    mesh_cli.add_parsers(sub)
    volume_cli.add_parsers(sub)
