"""``minerail config show``: the resolved configuration."""

from __future__ import annotations

from minerail.commands._common import add_config_options, help_and_usage_error, subparser
from minerail.io import print_json


def register(sub) -> None:
    p = subparser(sub, "config", "show resolved configurations and presets",
                  "  minerail config show --preset paper\n"
                  "  minerail config show --config my_mine.toml --set adhesion.mu0=0.2\n"
                  "  minerail config list")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    show = csub.add_parser("show", help="print the resolved config as JSON")
    show.add_argument("--preset", default=None, help="preset name (same as --config NAME)")
    add_config_options(show)
    show.set_defaults(func=_show)
    lst = csub.add_parser("list", help="list the built-in presets")
    lst.set_defaults(func=_list)
    p.set_defaults(func=lambda args: help_and_usage_error(p))


def _show(args) -> int:
    from minerail.config import resolve

    cfg = resolve(args.preset or args.config, args.overrides)
    out = cfg.to_dict()
    out["config_hash"] = cfg.hash()
    print_json(out)
    return 0


def _list(args) -> int:
    from minerail.config import load_raw, preset_names

    for name in preset_names():
        print(f"{name:16s} {load_raw(name).get('description', '')}")
    return 0
