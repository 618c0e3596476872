"""Parameter tables of the nodes: one ``PARAMETERS = {name: (default, description)}`` dict per
node module, declared with descriptors, mirrored in ``config/<node>.yaml`` (a test checks
that the YAML keys equal the declared parameters). :func:`render_yaml` writes that YAML with
the description as the comment of every key, so the two cannot drift."""
from __future__ import annotations

import dataclasses
import json
import re
import sys


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        r = repr(v)  # YAML 1.1 (and ROS' parser) read 1e-05 as a string: write 1.0e-05
        if "e" in r and "." not in r:
            r = r.replace("e", ".0e")
        return r
    return json.dumps(v)


_SENTENCE_END = re.compile(r"\.\s+(?=[A-Z(]|\d{4}-\d\d-)")  # a capital, "(" or a date starts the next sentence


def field_summaries(cls, max_chars: int = 320) -> dict[str, str]:
    """``{field: summary}`` of a parameter dataclass from its docstring, which documents
    the fields as indented entries (``name = default [unit]: text`` or ``name: text``, a
    head may name several fields, ``a / b = 1 / 2: ...``; continuation lines indented
    deeper, section titles less): the first sentence of the entry whose head names the
    field, else of the first entry that mentions it; fields it does not document are left
    out. Whitespace is collapsed; longer summaries are cut at ``max_chars`` with "..."."""
    lines = (cls.__doc__ or "").expandtabs().splitlines()[1:]
    indents = [len(ln) - len(ln.lstrip()) for ln in lines if ln.strip()]
    if not indents:
        return {}
    entry_indent = min(i for i in indents if i > min(indents)) if len(set(indents)) > 1 else min(indents)
    entries: list[str] = []
    for ln in lines:
        ind = len(ln) - len(ln.lstrip())
        if not ln.strip():
            continue
        if ind == entry_indent:
            entries.append(ln.strip())
        elif ind > entry_indent and entries:
            entries[-1] += " " + ln.strip()
    heads = [re.split(r"[:=]", e, maxsplit=1)[0] for e in entries]
    out = {}
    for f in dataclasses.fields(cls):
        word = re.compile(rf"(?<![\w.]){re.escape(f.name)}(?![\w])")
        hit = next((e for e, h in zip(entries, heads) if word.search(h)), None)
        if hit is None:
            hit = next((e for e in entries if word.search(e)), None)
        if hit is None:
            continue
        text = " ".join(_SENTENCE_END.split(hit, maxsplit=1)[0].split()).rstrip(".")
        out[f.name] = text if len(text) <= max_chars else text[:max_chars - 3].rstrip() + "..."
    return out


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def coerce_value(default, value):
    """``value`` cast to ``default``'s type where YAML / the command line is ambiguous (``2``
    for a float parameter, ``[1, 2]`` for a float list), else ``value`` unchanged: rclpy
    refuses such overrides although they mean the float."""
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (isinstance(default, list) and default and isinstance(default[0], float) and isinstance(value, (list, tuple))
            and value and all(_is_number(x) for x in value)):
        return [float(x) for x in value]
    return value


def has_type(value, default) -> bool:
    """True when ``value`` (after :func:`coerce_value`) has ``default``'s ROS parameter type."""
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, float)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, list):  # rclpy cannot type an empty list (it takes it for bytes)
        return isinstance(value, list) and bool(value) and (not default or all(has_type(x, default[0])
                                                                               for x in value))
    return True


def type_name(default) -> str:
    """``default``'s ROS parameter type in words ("an integer", "a non-empty list of numbers")."""
    if isinstance(default, bool):
        return "a boolean (true / false)"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float):
        return "a number"
    if isinstance(default, str):
        return "a string"
    if isinstance(default, list):
        inner = type_name(default[0]) if default else "values"
        inner = {"a boolean (true / false)": "booleans", "an integer": "integers", "a number": "numbers",
                 "a string": "strings"}.get(inner, inner)
        return f"a non-empty list of {inner}"
    return type(default).__name__


def render_yaml(node_name: str, parameters: dict, header: str = "") -> str:
    """``<node_name>: ros__parameters:`` YAML of ``parameters`` with one comment per key."""
    lines = [f"# {header}" if header else f"# {node_name} parameters", f"{node_name}:", "  ros__parameters:"]
    for name, (default, desc) in parameters.items():
        lines.append(f"    {name}: {_yaml_value(default)}  # {desc}")
    return "\n".join(lines) + "\n"


def write_config(module_name: str, path: str) -> None:
    """Regenerate ``path`` from ``<module>.PARAMETERS`` / ``NODE_NAME`` (after a parameter
    table changed): ``python -m mocap_nodes.nodes.params mocap_nodes.nodes.physics_node config/physics.yaml``."""
    import importlib
    mod = importlib.import_module(module_name)
    header = (f"{mod.NODE_NAME} parameters ({module_name.replace('.', '/')}.py); generated by "
              "mocap_nodes.nodes.params.render_yaml, values = the declared defaults")
    with open(path, "w", encoding="utf-8") as f:
        f.write(render_yaml(mod.NODE_NAME, mod.PARAMETERS, header))


README_BEGIN = "<!-- parameters:begin (generated: python -m mocap_nodes.nodes.params --readme README.md) -->"
README_END = "<!-- parameters:end -->"


_RST_ROLE = re.compile(r":(?:class|data|func|meth|attr|mod|obj):`~?([^`]+)`")


def _md_cell(text: str, code: bool = False) -> str:
    """A table cell: ``|`` escaped; outside code spans also ``<`` / ``>`` (not HTML tags), and
    the docstrings' reST (``:class:`~a.B```, double backquotes) becomes Markdown code."""
    text = str(text).replace("|", "\\|").replace("\n", " ")
    if code:
        return text
    text = _RST_ROLE.sub(lambda m: "`" + m.group(1).split(".")[-1] + "`", text).replace("``", "`")
    parts = text.split("`")  # odd parts are code spans: no entities there
    return "`".join(p if k % 2 else p.replace("<", "&lt;").replace(">", "&gt;") for k, p in enumerate(parts))


def render_markdown(nodes: list) -> str:
    """The README's parameter tables: one collapsed ``<details>`` table (parameter, default,
    description) per ``(node_name, config_file, parameters)`` of ``nodes``."""
    out = []
    for name, config_file, parameters in nodes:
        out += ["<details>", f"<summary><code>{name}</code>: {len(parameters)} parameters "
                             f"(<code>config/{config_file}</code>)</summary>", "",
                "| parameter | default | description |", "|---|---|---|"]
        for pname, (default, desc) in parameters.items():
            out.append(f"| `{pname}` | `{_md_cell(_yaml_value(default), code=True)}` | {_md_cell(desc)} |")
        out += ["", "</details>", ""]
    return "\n".join(out)


def package_parameter_tables() -> list:
    """``[(node_name, config_file, PARAMETERS)]`` of every node of the package, in launch order."""
    import importlib
    from ..launch_config import NODES
    return [(n.name, n.config_file, importlib.import_module(n.module).PARAMETERS) for n in NODES.values()]


def readme_with_parameters(readme_text: str) -> str:
    """``readme_text`` with the section between :data:`README_BEGIN` and :data:`README_END`
    replaced by :func:`render_markdown` of every node."""
    head, sep, rest = readme_text.partition(README_BEGIN)
    _, sep2, tail = rest.partition(README_END)
    if not (sep and sep2):
        raise ValueError(f"the README has no {README_BEGIN} ... {README_END} section")
    return head + README_BEGIN + "\n" + render_markdown(package_parameter_tables()) + README_END + tail


USAGE = "usage: python -m mocap_nodes.nodes.params NODE_MODULE CONFIG_YAML | --readme README.md"


def main(argv: list) -> int:
    """Regenerate a node's config YAML or the README's parameter tables; 0, or 2 with a
    one-line error (unknown module, unreadable / unwritable file, README without markers)."""
    try:
        if len(argv) == 2 and argv[0] == "--readme":
            with open(argv[1], encoding="utf-8") as f:
                text = readme_with_parameters(f.read())
            with open(argv[1], "w", encoding="utf-8") as f:
                f.write(text)
        elif len(argv) == 2 and not argv[0].startswith("-"):
            write_config(argv[0], argv[1])
        else:
            print(USAGE, file=sys.stderr)
            return 2
    except (ImportError, AttributeError, OSError, ValueError) as exc:  # AttributeError: no PARAMETERS
        print(f"params: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
