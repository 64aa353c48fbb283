"""The help a new user reads: every flag's default in its help, and one example command at the
end of each verb's help (kept on its own lines). :func:`finish_help` is applied to the verbs'
subparsers once they are all registered (``build_parser``)."""

from __future__ import annotations

import argparse

__all__ = ["EXAMPLES", "HelpFormatter", "finish_help"]

#: one example command per verb (and per sub-mode, keyed "verb mode"), printed at the end of its ``--help``
EXAMPLES: dict[str, str] = {
    "scene": "facadebench scene paper --min-partners 3",
    "targets": "facadebench targets -o sheet.svg --scene quick",
    "render": "facadebench render quick -o out/quick --scale 0.5 --spp 8",
    "family": "facadebench family docs/examples/family.toml -o out/family",
    "detect": "facadebench detect out/quick",
    "adjust": "facadebench adjust out/quick --control case1 --ap brown -o out/quick/adj",
    "evaluate": "facadebench evaluate out/quick/adj",
    "verify": "facadebench verify out/quick",
    "external": "facadebench external colmap out/quick",
    "external opencv": "facadebench external opencv out/quick --flags FIX_K3",
    "study": "facadebench study paper -o out/paper --scale 0.5 --spp 16",
    "study distortion": "facadebench study distortion -o out/distortion --quick",
    "demo": "facadebench demo -o out/demo",
    "lens": "facadebench lens wide-22mm -o out/lens",
    "design": "facadebench design paper --sigma-mm 1 -o out/design",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Description and epilog kept as written; ``(default: X)`` appended to each option's help
    whose default is a value (not None or False) and whose text does not already state it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            default not in (None, False, argparse.SUPPRESS)
            and "%(default)" not in text
            and "default" not in text
            and (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))
        ):
            text += " (default: %(default)s)"
        return text.strip()


def finish_help(subparsers: argparse._SubParsersAction) -> None:
    """Give each verb's parser, and each of its sub-modes' (``study paper``, ``external
    colmap``), the :class:`HelpFormatter` and its example as the epilog (a sub-mode's: its own
    entry ``"verb mode"`` in :data:`EXAMPLES`, else the verb's when that runs this mode; a verb
    without an entry gets none)."""
    for name, parser in subparsers.choices.items():
        parser.formatter_class = HelpFormatter
        more = [v for k, v in EXAMPLES.items() if k.startswith(f"{name} ")]  # a verb's sub-modes
        if name in EXAMPLES:
            parser.epilog = f"example{'s' if more else ''}:\n  " + "\n  ".join([EXAMPLES[name]] + more)
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction):
                continue
            for mode, modeparser in action.choices.items():
                modeparser.formatter_class = HelpFormatter
                own = EXAMPLES.get(f"{name} {mode}")
                if own is None and EXAMPLES.get(name, "").startswith(f"facadebench {name} {mode} "):
                    own = EXAMPLES[name]
                if own is not None:
                    modeparser.epilog = f"example:\n  {own}"
