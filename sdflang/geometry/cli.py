"""The geometry commands of sdfc: mesh, voxelize, slice and measure (spec/geometry.md)."""

from __future__ import annotations


def add_parsers(sub) -> None:
    from . import mesh_cli

    mesh_cli.add_parsers(sub)
    __import__(f"{__package__}.volume_cli", fromlist=["add_parsers"]).add_parsers(sub)
