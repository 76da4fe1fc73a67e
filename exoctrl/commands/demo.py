"""``exoctrl demo``: the README's main job."""

from __future__ import annotations

import argparse

HELP = "Run the main demonstration"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", default="exoctrl-demo", help="folder for figures and metrics")


def run(args: argparse.Namespace) -> int:
    print("exoctrl demo: not built yet")
    return 0
