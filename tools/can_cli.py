"""`diffbot-can`: CAN bus diagnostics for bringing up and debugging the robot.

Every command takes the python-can bus options (--interface/--channel/--bitrate/--bus-arg);
dump, busload, scan, monitor and latency also read recorded logs (--log FILE). Frames are
decoded with the project's DBC through diffbot_hw.protocol. Commands that move a motor
(send) always leave it idle when they end, also on Ctrl-C and on errors.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tools.candiag import busload, dump, latency, monitor, record, scan, send
from tools.candiag.source import HelpFormatter, ToolError, finalize_bus_args

PROG = "diffbot-can"

EXAMPLES = """\
commands:
  dump      decoded frames, one per line (or candump -L with --raw)
  monitor   live table per axis and bus totals, refreshed in place (q or Ctrl-C quits)
  busload   bus load per message and total, exact and worst-case bit stuffing
  scan      which drives answer (heartbeat), with node id, state and errors
  send      request a state, clear errors, torque for a bounded time, estop, read a Get_
  record    write the bus to a python-can log (.log, .asc, .blf)
  replay    play a log back onto a bus with its timing
  latency   command-to-feedback and feedback period statistics per axis

examples:
  diffbot-can scan                              # socketcan can0
  diffbot-can scan --config config/robot.toml   # the daemon's bus
  diffbot-can -h; diffbot-can dump -h           # help with examples for each command
  diffbot-can monitor -i remote -c ws://127.0.0.1:54701/
  diffbot-can send torque --node 0 --torque 0.5 --duration 2 --yes
  diffbot-can record --duration 30 run.blf && diffbot-can latency --log run.blf

bus: -i/-c/-b on the command line, else the [bus] of --config (a diffbotd TOML), \
else $DIFFBOT_CAN_INTERFACE, $DIFFBOT_CAN_CHANNEL, $DIFFBOT_CAN_BITRATE, else socketcan can0.

exit status: 0 ok, 1 failure (bus cannot be opened, no drive answers, ...), 2 usage \
error, 130 interrupted before the command could finish.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="CAN bus diagnostics for diffbot's ODrive CANSimple drives.",
        epilog=EXAMPLES,
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in (dump, monitor, busload, scan, send, record, latency):
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        finalize_bus_args(args)
        return int(args.run(args, sys.stdout) or 0)
    except ToolError as exc:
        sys.stdout.flush()
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        sys.stdout.flush()
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `diffbot-can dump | head`: the reader went away; not an error of ours.
        return 0


if __name__ == "__main__":
    sys.exit(main())
