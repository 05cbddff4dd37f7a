"""``vinebench tools``: the shipped cutting tools, one per line: name, opening, maximum force, kind."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("tools", help="list the shipped cutting tools (--tool NAME): opening, maximum force, kind")
    p.set_defaults(func=run)


def tool_line(tool) -> str:
    """One tool's line: ``name  opening  max force  kind``."""
    return f"{tool.name:<12} {tool.jaw_opening_m * 1000:3.0f} mm  {tool.max_force_n:5.0f} N  {tool.kind}"


def run(args) -> int:  # noqa: ARG001
    from control.tool_spec import load_tool, shipped_tools

    for name in shipped_tools():
        print(tool_line(load_tool(name)))
    return 0
