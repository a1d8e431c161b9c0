"""The table of config fields and their defaults, generated from the configs.

``python -m experiments.config_table`` prints a Markdown table with one row per config field
and one column per task (the paper's, and the deep agent's other point mazes), holding the
default of ``pe_jax.config(task)``.
``docs/replication.md`` carries this table (a test checks it is current), so every replication
assumption — each one a config field — is visible with its default. The meaning of each
field is in the docstrings of :class:`pe_jax.config_tabular.TabularConfig` and
:class:`pe_jax.config_deep.DeepConfig`.
"""

from __future__ import annotations

import dataclasses

from pe_jax.config import DEEP_TASKS  # the deep agent's tasks, one column each

TABULAR_TASKS = (
    "MiniGrid-FourRooms-v0",
    "MiniGrid-LavaCrossingS9N1-v0",
    "MiniGrid-LavaGapS7-v0",
)
BEGIN = "<!-- config-table:begin -->"
END = "<!-- config-table:end -->"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple) and not value:
        return "()"
    return str(value).replace("|", "\\|")


def _table(tasks: tuple[str, ...]) -> list[str]:
    import pe_jax

    cfgs = [pe_jax.config(t) for t in tasks]
    short = [t.removeprefix("MiniGrid-").removesuffix("-v0") for t in tasks]
    lines = [
        "| field | static | " + " | ".join(short) + " |",
        "|---|---|" + "---|" * len(tasks),
    ]
    for f in dataclasses.fields(cfgs[0]):
        if f.name == "task":
            continue
        static = "yes" if f.metadata.get("pytree_node", True) is False else "no"
        vals = " | ".join(f"`{_fmt(getattr(c, f.name))}`" for c in cfgs)
        lines.append(f"| `{f.name}` | {static} | {vals} |")
    return lines


def markdown() -> str:
    """The two tables (tabular agent, deep agent) as Markdown between the README markers."""
    out = [BEGIN, "", "Tabular agent (`TabularConfig`):", ""]
    out += _table(TABULAR_TASKS)
    out += ["", "Deep agent (`DeepConfig`):", ""]
    out += _table(DEEP_TASKS)
    out += ["", END]
    return "\n".join(out)


if __name__ == "__main__":
    print(markdown())
