"""The ``tgsformer`` command: one entry point with a subcommand per job.

Each subcommand lives in its own module with a ``main(argv) -> int`` and is imported only when
used, so ``tgsformer --help`` is instant and the training commands never import rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("tgsformer_ros.demo", "run the whole product on a synthetic room: bag -> node -> map -> Rerun"),
    "generate": ("tgsformer_core.data.synthetic", "write the synthetic indoor benchmark (Occ-ScanNet + EmbodiedOcc formats)"),
    "convert": ("bags.convert", "convert a ScanNet-style sequence to a rosbag2 MCAP bag"),
    "play": ("bags.play", "replay a bag through rclpy (raw CDR) with /clock"),
    "record": ("bags.record", "record topics to an MCAP bag"),
    "run": ("bags.run", "run the mapper pipeline straight from a bag, without DDS (deterministic)"),
    "objects": ("tgsformer_ros.objects_cli", "list the objects (instances, boxes, ids) of a saved map (--json)"),
    "train": ("tgsformer_core.training.train", "train stage 1 (monocular) or stage 2 (embodied); torchrun-ready"),
    "eval": ("tgsformer_core.evaluation.evaluate", "evaluate with the local and embodied protocols; torchrun-ready"),
    "bench": ("tgsformer_ros.bench", "run the benchmark scripts and print their tables"),
    "doctor": ("tgsformer_ros.doctor", "print Python, torch build / device, rclpy distro / RMW, tf2_msgs, DDS set-up (--json)"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tgsformer",
        description="TGSFormer: online semantic occupancy mapping from a moving RGB(-D) camera.",
        epilog="Run 'tgsformer <command> --help' for a command's options.",
    )
    sub = p.add_subparsers(dest="command", metavar="<command>")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        parser.print_usage(sys.stderr)
        print(f"tgsformer: unknown command {name!r}; expected one of {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
