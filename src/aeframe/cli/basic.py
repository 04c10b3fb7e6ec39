"""``aeframe plugins`` and ``aeframe aircraft show``."""

from __future__ import annotations

import argparse

from ..aero.aircraft import load_aircraft
from ..core.registry import REGISTRY


def add_arguments_plugins(p: argparse.ArgumentParser) -> None:
    p.add_argument("--kind", choices=["model", "estimator", "datasource"],
                   help="only this kind of plugin")


def run_plugins(args: argparse.Namespace) -> int:
    rows = [r for r in REGISTRY.plugins() if args.kind in (None, r.kind)]
    w = max([len(r.name) for r in rows] + [4])
    print(f"{'kind':<11} {'name':<{w}} {'distribution':<22} {'target':<45} status")
    for r in rows:
        print(f"{r.kind:<11} {r.name:<{w}} {r.distribution:<22} {r.target:<45} {r.status}")
    return 0 if all(r.status == "ok" for r in rows) else 1


def add_arguments_aircraft(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["show"], help="what to do")
    p.add_argument("aircraft", help="built-in name (c2, c3) or TOML path")


def run_aircraft(args: argparse.Namespace) -> int:
    print(load_aircraft(args.aircraft).describe())
    return 0
