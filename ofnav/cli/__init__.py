"""The ``ofnav`` command: one subcommand per module, each with a ``register(subparsers)``.

ofnav up                                    start the real-time system (ofnav/cli/up.py)
ofnav run SCENARIO [--seed N] [--out DIR]   fly a scenario in lockstep (ofnav/cli/run.py)
ofnav replay FLIGHT.tlog [--speed X] [--start S]   a recorded flight on the GCS panel (ofnav/cli/replay.py)
ofnav flow VIDEO_OR_DEVICE                  the ground's optic flow alone on a video (ofnav/cli/flow.py)
ofnav link cut|restore|loss PCT|delay MS|status   the running system's radio (ofnav/cli/link.py)
ofnav fault KIND [--duration S] [--magnitude X] | clear | status   break a part of the running system
                                            (ofnav/cli/fault.py)
ofnav keygen                                create the radio signing key (ofnav/cli/keygen.py)
"""

from __future__ import annotations

import argparse
import sys

from ofnav.cli import fault, flow, keygen, link, replay, run, up

#: The modules that add subcommands, in the order ``ofnav --help`` lists them.
COMMAND_MODULES = (up, run, replay, flow, link, fault, keygen)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="ofnav", description="Optic-flow autopilot: simulator, flight software, ground station."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(subparsers)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
