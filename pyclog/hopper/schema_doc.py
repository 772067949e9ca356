"""docs/schema.md: every scene key of the schema (pyclog.hopper.config.schema_rows) as Markdown tables,
one per section, what `pyclog schema --markdown` prints. A `|` inside a cell (the choices of a key)
is escaped, so every row has exactly the header's five columns."""

from __future__ import annotations

from pyclog.hopper.config import schema_rows

COLUMNS = ("key", "unit", "range", "default", "meaning")

INTRO = ("Generated from `pyclog/hopper/config.py` (`SCHEMA`) by `pyclog schema --markdown`; every key of a scene "
         "file, its unit, allowed range, default and meaning. Lengths are stored in metres and may be written "
         "as a number (m) or a string with a unit: `\"3 d\"` (grain diameters), `\"1.5 mm\"`, `\"0.2 cm\"`, "
         "`\"0.002 m\"`. A range `(a, b]` excludes a and includes b; `a \\| b` lists the allowed values.")


def cell(text: str) -> str:
    """A table cell: `|` escaped (Markdown would end the cell there), no line breaks."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def schema_markdown() -> str:
    lines = ["# Scene keys", "", INTRO, ""]
    section = None
    for r in schema_rows():
        s = r["key"].split(".", 1)[0]
        if s != section:
            if section is not None:
                lines.append("")
            section = s
            lines += [f"## [{s}]", "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
        lines.append(f"| `{r['key']}` | {cell(r['unit'])} | {cell(r['range'])} | `{cell(r['default'])}` | "
                     f"{cell(r['meaning'])} |")
    lines.append("")
    return "\n".join(lines)
