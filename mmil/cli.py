"""The ``mmil`` console command: ``mmil train ...`` is ``python -m mmil.train ...``.

Each subcommand is one of the ``python -m mmil.X`` commands, called with the rest of the command
line; ``python -m mmil.X`` keeps working. The modules are imported only when their subcommand
runs, so ``mmil --help`` is instant.

Examples:
    >>> sorted(COMMANDS)[:4]
    ['attribution', 'collect', 'compare', 'data']
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

#: Subcommand -> (module whose ``main(argv)`` runs it, one line of help).
COMMANDS: dict[str, tuple[str, str]] = {
    "collect": ("mmil.collect", "scripted-expert demonstrations on disk"),
    "train": ("mmil.train", "train a policy (collects the default demos when missing)"),
    "eval": ("mmil.eval", "score a run on the task's variants or in your own env"),
    "compare": ("mmil.compare", "two evaluations on the same trials, paired"),
    "experiment": ("mmil.experiment", "the paper's experiments and beyond, as grids"),
    "preview": ("mmil.preview", "image, tracked mask and PixMix side by side"),
    "attribution": ("mmil.attribution", "GradCAM strips per camera"),
    "data": ("mmil.data.__main__", "verify, describe, import and export datasets"),
    "serve": ("mmil.serve", "serve the policy to robot clients (ZeroMQ)"),
    "export": ("mmil.export", "export the policy as ONNX graphs"),
    "summary": ("mmil.policies.summary", "parameter counts of a preset's policy"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return (
        "usage: mmil COMMAND [ARGS ...]   (the same as python -m mmil.COMMAND ARGS ...)\n\n"
        "commands:\n" + "\n".join(lines) + "\n\n`mmil COMMAND --help` lists a command's options."
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mmil COMMAND ARGS``; returns the command's exit code (2 for an unknown command)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(
            f"error: unknown command {name!r}. Valid choices: {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    code = importlib.import_module(COMMANDS[name][0]).main(rest)
    return 0 if code is None else int(code)


if __name__ == "__main__":
    sys.exit(main())
