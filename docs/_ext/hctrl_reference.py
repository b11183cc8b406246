"""References generated from the code, so that nothing is written twice.

- ``hctrl-cli``: every ``hctrl`` command and option, from :func:`hctrl_sumo.cli.build_parser`.
- ``hctrl-config CLASS``: every key of a spec dataclass (and of its sub-tables) with its type, default, unit and
  check, from the fields' metadata (``doc``, ``positive``, ``min`` ...). A key without a ``doc`` stops the build.
- ``hctrl-api PACKAGE``: autodoc of the package and each of its modules.
- The Results pages: ``docs/results.md`` split at its ``##`` headings into ``docs/results/``, one page per
  experiment, the text unchanged (its headings one level up), remade at every build.
"""

from __future__ import annotations

import argparse
import builtins
import dataclasses
import importlib
import pkgutil
import re
import sys
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx import addnodes
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError
from sphinx.transforms.post_transforms import SphinxPostTransform
from sphinx.util.docutils import SphinxDirective

DOCS = Path(__file__).resolve().parents[1]
UNIT = re.compile(r"\s*\[([^\[\]]+)\]$")
"""A field doc's trailing ``[unit]`` (the bank's convention, e.g. ``"plan length [steps]"``)."""


def _literal(text: str, language: str = "text") -> nodes.literal_block:
    block = nodes.literal_block(text, text)
    block["language"] = language
    return block


def _para(*parts: nodes.Node | str) -> nodes.paragraph:
    return nodes.paragraph("", "", *[nodes.Text(p) if isinstance(p, str) else p for p in parts])


def _table(header: list[str], rows: list[list[nodes.Node | str]], widths: list[int]) -> nodes.table:
    table = nodes.table(classes=["hctrl-reference", "colwidths-given"])
    group = nodes.tgroup(cols=len(header))
    table += group
    group.extend(nodes.colspec(colwidth=w) for w in widths)
    head = nodes.thead()
    group += head
    body = nodes.tbody()
    group += body
    for target, cells in ((head, header), *((body, r) for r in rows)):
        row = nodes.row()
        for cell in cells:
            entry = nodes.entry()
            entry += cell if isinstance(cell, nodes.paragraph) else _para(cell)
            row += entry
        target += row
    return table


def _section(directive: SphinxDirective, title: str, name: str) -> nodes.section:
    """A section with a label ``name`` that ``{ref}`` reaches from any page."""
    section = nodes.section(ids=[name], names=[name])
    section += nodes.title(title, title)
    directive.state.document.note_explicit_target(section)
    return section


# --- the CLI ---------------------------------------------------------------------------------------------------


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices.items())
    return []


def _help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    # argparse's own expansion: %(default)s, %(choices)s and %% as --help prints them
    return parser._get_formatter()._expand_help(action) if action.help else ""


def _option_rows(parser: argparse.ArgumentParser) -> list[list[nodes.Node | str]]:
    rows: list[list[nodes.Node | str]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
            continue
        names = ", ".join(action.option_strings) or action.metavar or action.dest
        if action.nargs != 0:
            value = (action.metavar if isinstance(action.metavar, str) else None) or (
                "{" + ",".join(map(str, action.choices)) + "}" if action.choices else action.dest.upper())
            names += " " + value if action.option_strings else ""
        required = "required" if action.required and action.option_strings else ""
        default = action.default
        shown = "" if default in (None, False, argparse.SUPPRESS) or action.nargs == 0 else repr(default)
        rows.append([_para(nodes.literal(names, names)), required or shown, _help(parser, action)])
    return rows


def _command_section(directive: SphinxDirective, path: str, parser: argparse.ArgumentParser) -> nodes.section:
    section = _section(directive, path, "cli-" + path.replace(" ", "-"))
    what, _, example = (parser.description or "").partition("\n\nexample:\n")
    for paragraph in what.split("\n\n"):
        if paragraph.strip():
            section += _para(" ".join(paragraph.split()))
    if example.strip():
        section += _literal("\n".join(line.strip() for line in example.strip().splitlines()), "console")
    section += _literal(parser.format_usage().removeprefix("usage: ").strip())
    section += _table(["option", "default", "what it does"], _option_rows(parser), [28, 12, 60])
    for name, sub in _subcommands(parser):
        section += _command_section(directive, f"{path} {name}", sub)
    return section


class CliDirective(SphinxDirective):
    """Every ``hctrl`` command, option and default, as ``hctrl ... --help`` states them."""

    def run(self) -> list[nodes.Node]:
        from hctrl_sumo.cli import build_parser

        parser = build_parser()
        return [_command_section(self, f"hctrl {name}", sub) for name, sub in _subcommands(parser)]


# --- spec dataclasses ------------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return f"{_type_name(args[0])} or none"
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array of {_type_name(args[0])}"
        return "array [" + ", ".join(_type_name(a) for a in args) + "]"
    return {str: "string", int: "integer", float: "number", bool: "boolean"}.get(tp, getattr(tp, "__name__", str(tp)))


def _toml(value: Any) -> str:
    if value is None:
        return "none (unset)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _check(meta: typing.Mapping[str, Any]) -> str:
    parts = []
    if meta.get("positive"):
        parts.append("> 0")
    if meta.get("non_negative"):
        parts.append(">= 0")
    if "min" in meta:
        parts.append(f">= {meta['min']}")
    if "max" in meta:
        parts.append(f"<= {meta['max']}")
    if "choices" in meta:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    if meta.get("non_empty"):
        parts.append("not empty")
    return "; ".join(parts)


def _first_line(cls: type) -> str:
    return " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())


def _lookup(values: dict[str, Any] | None, key: str) -> Any:
    node: Any = values
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return dataclasses.MISSING
        node = node[part]
    return node


class ConfigDirective(SphinxDirective):
    """The keys of a spec dataclass, one table per TOML table.

    Options: ``table`` the TOML table the keys live in (``run``, ``bank``); ``values`` a TOML file whose values are
    shown beside the defaults (a bundled spec, for specs whose keys have no default).
    """

    required_arguments = 1
    option_spec = {"table": str, "values": str}

    def run(self) -> list[nodes.Node]:
        path = self.arguments[0]
        module, _, name = path.rpartition(".")
        cls = getattr(importlib.import_module(module), name)
        values = None
        if "values" in self.options:
            file = (DOCS / self.options["values"]).resolve()
            self.env.note_dependency(str(file))
            values = tomllib.loads(file.read_text())
        table = self.options.get("table", "")
        if values is not None and table:
            values = values.get(table, {})
        return self._tables(cls, table, "", values)

    def _tables(self, cls: type, table: str, prefix: str, values: dict[str, Any] | None) -> list[nodes.Node]:
        hints = typing.get_type_hints(cls)
        rows, nested = [], []
        header = ["key", "type", "default" if values is None else f"default ({self.options['values']})", "unit",
                  "check", "what it is"]
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            key, tp = prefix + f.name, hints[f.name]
            if dataclasses.is_dataclass(tp):
                nested.append((tp, key))
                continue
            doc = f.metadata.get("doc")
            if not doc:
                source = importlib.import_module(cls.__module__).__file__
                raise ExtensionError(f"{cls.__name__}.{f.name} ({source}): the key has no 'doc' in its field "
                                     "metadata, so the reference cannot say what it is")
            unit = f.metadata.get("unit", "")
            found = UNIT.search(doc)
            if not unit and found:
                unit, doc = found.group(1), doc[:found.start()]
            if f.default is not dataclasses.MISSING:
                default = _toml(f.default)
            elif f.default_factory is not dataclasses.MISSING:
                default = _toml(f.default_factory())
            else:
                default = "required"
            shown = _lookup(values, key)
            if shown is not dataclasses.MISSING:
                default = f"{default}: {_toml(shown)}" if default != "required" else _toml(shown)
            rows.append([_para(nodes.literal(key, key)), _type_name(tp), default, unit, _check(f.metadata), doc])
        name = table + ("." if table and prefix else "") + prefix.rstrip(".")
        out: list[nodes.Node] = []
        body: nodes.Element = nodes.container()
        if name:  # a TOML table of its own: a section that a page can link to
            label = "config-" + self.arguments[0].rpartition(".")[2].lower() + "-" + re.sub(r"\W+", "-", name)
            body = _section(self, f"[{name}]", label)
        body += _para(_first_line(cls))
        if rows:
            body += _table(header, rows, [25, 10, 13, 6, 12, 34])
        out.append(body)
        for sub, key in nested:
            out.extend(self._tables(sub, table, key + ".", values))
        return out


# --- the Python API -------------------------------------------------------------------------------------------


class ApiDirective(SphinxDirective):
    """``automodule`` of a package and of each of its modules, members in source order."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        package = importlib.import_module(self.arguments[0])
        names = [package.__name__] + sorted(m.name for m in pkgutil.iter_modules(package.__path__,
                                                                                 package.__name__ + ".")
                                            if not m.ispkg and not m.name.endswith("__main__"))
        lines: list[str] = []
        for name in names:
            lines += [name, "-" * len(name), "", f".. automodule:: {name}", "   :members:", ""]
        node = nodes.section()
        node.document = self.state.document
        self.state.nested_parse(StringList(lines, source=f"<hctrl-api {package.__name__}>"), self.content_offset,
                                node, match_titles=True)
        return list(node.children)


# --- short names in docstrings --------------------------------------------------------------------------------


def _attribute(scope: Any, parts: list[str]) -> Any:
    for part in parts:
        scope = getattr(scope, part, dataclasses.MISSING)
        if scope is dataclasses.MISSING:
            break
    return scope


def _named(modname: str | None, clsname: str | None, target: str) -> tuple[Any, str] | None:
    """The object a docstring's ``target`` names, looked up as Python would from where it is written (its class,
    its module), else as an absolute dotted path; with the dotted name of the scope it was found in."""
    parts = target.split(".")
    try:
        module = importlib.import_module(modname) if modname else None
    except ImportError:
        module = None
    if module is not None:
        if clsname:
            obj = _attribute(_attribute(module, clsname.split(".")), parts)
            if obj is not dataclasses.MISSING:
                return obj, f"{modname}.{clsname}"
        obj = _attribute(module, parts)
        if obj is not dataclasses.MISSING:
            return obj, modname
    for i in range(len(parts) - 1, 0, -1):  # an absolute path: the longest importable module prefix
        try:
            module = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        obj = _attribute(module, parts[i:])
        return None if obj is dataclasses.MISSING else (obj, ".".join(parts[:i]))
    # an annotation outside any module's context (an attribute's type): the one object the package's modules
    # import under that name
    seen = {id(m.__dict__[target]): (m.__dict__[target], name) for name, m in list(sys.modules.items())
            if name.startswith("hctrl_sumo") and m is not None and target in getattr(m, "__dict__", {})}
    return next(iter(seen.values())) if len(seen) == 1 else None


def _resolve(app: Sphinx, env: Any, node: nodes.Element, contnode: nodes.Element) -> nodes.Node | None:
    """A short name the Python domain did not find: linked to the object it names where this site documents it,
    to its module's section where that module documents it without an entry of its own (a constant, a private
    helper), or left as text where it is another package's; a name that names nothing stays a warning."""
    if node.get("refdomain") != "py":
        return None
    from sphinx.util.nodes import make_refnode

    target = node["reftarget"].lstrip("~.")
    found = _named(node.get("py:module"), node.get("py:class"), target)
    domain = env.get_domain("py")
    if found is None:
        matches = [name for name in domain.objects if name.endswith("." + target) and name.startswith("hctrl_sumo.")]
        if len(matches) != 1:
            return None
        full = matches[0]
    else:
        obj, where = found
        owner = getattr(obj, "__module__", None) if isinstance(obj, type) or callable(obj) else None
        named = f"{owner}.{obj.__qualname__}" if owner and hasattr(obj, "__qualname__") else None
        full = named or f"{where}.{target.rpartition('.')[2]}"
        if not full.startswith("hctrl_sumo"):
            return contnode  # numpy's, torch's, SB3's ...: documented on their own sites, out of this one's reach
    while full and full not in domain.objects:  # an entry-less member: its class's entry, else its module's
        full = full.rpartition(".")[0]
    if not full:
        return None
    entry = domain.objects[full]
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, full)


PARAMS = re.compile(r"^(\s*:param )([A-Za-z_]\w*(?:, [A-Za-z_]\w*)+):")


def _joint_params(app: Sphinx, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """``:param a, b, c: text`` (one text for several parameters): one field named ``a,b,c``. Sphinx would read
    ``a, b,`` as the type of ``c`` and link the names as types."""
    for i, line in enumerate(lines):
        lines[i] = PARAMS.sub(lambda m: m.group(1) + m.group(2).replace(", ", ",") + ":", line)


class BuiltinNames(SphinxPostTransform):
    """A type written in a docstring or an annotation that names a builtin (``type``, ``dict``), or that Sphinx
    could not split (``dict[str``): text, never a link. Python's fuzzy fallback would otherwise match it to any
    attribute of that name (``ActionConfig.type``)."""

    default_priority = 5  # before Sphinx's ReferencesResolver (10)

    def run(self, **kwargs: Any) -> None:
        for node in list(self.document.findall(addnodes.pending_xref)):
            target = node.get("reftarget", "")
            if node.get("refdomain") == "py" and ("[" in target or hasattr(builtins, target)):
                node.replace_self(node.children or [nodes.Text(target)])


# --- Results pages --------------------------------------------------------------------------------------------


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")[:60].rstrip("-")


def split_results(source: Path, out: Path) -> list[str]:
    """``source`` split at its level-2 headings (outside code fences) into ``out/<slug>.md``, each heading one
    level up, and ``out/index.md``: the text before the first, then a table of contents; the pages' names."""
    chunks: list[list[str]] = [[]]
    fence = None
    for line in source.read_text().splitlines():
        mark = re.match(r"^(```+|~~~+)", line)
        if mark:
            fence = None if fence and line.startswith(fence) else (fence or mark.group(1))
        if fence is None and line.startswith("## "):
            chunks.append([])
        chunks[-1].append(line)
    out.mkdir(exist_ok=True)
    pages, texts = [], {}
    for chunk in chunks[1:]:
        title = chunk[0][3:].strip()
        slug = _slug(title)
        while slug in texts:
            slug += "-2"
        fence = None
        lifted = []
        for line in chunk:
            mark = re.match(r"^(```+|~~~+)", line)
            if mark:
                fence = None if fence and line.startswith(fence) else (fence or mark.group(1))
            lifted.append(line[1:] if fence is None and re.match(r"^##+ ", line) else line)
        pages.append(slug)
        texts[slug] = "\n".join(lifted) + "\n"
    toc = ["", "```{toctree}", ":maxdepth: 1", "", *pages, "```", ""]
    texts["index"] = "\n".join(chunks[0] + toc)
    for stale in out.glob("*.md"):
        if stale.stem not in texts:
            stale.unlink()
    for slug, text in texts.items():
        page = out / f"{slug}.md"
        if not page.is_file() or page.read_text() != text:  # unchanged pages keep their time: no rebuild
            page.write_text(text)
    return pages


def _make_results(app: Sphinx) -> None:
    split_results(DOCS / "results.md", DOCS / "results")


def setup(app: Sphinx) -> dict[str, Any]:
    app.setup_extension("sphinx.ext.autodoc")  # the API pages' docstrings, and its event below
    app.add_directive("hctrl-cli", CliDirective)
    app.add_directive("hctrl-config", ConfigDirective)
    app.add_directive("hctrl-api", ApiDirective)
    app.connect("builder-inited", _make_results)
    app.connect("missing-reference", _resolve)
    app.connect("autodoc-process-docstring", _joint_params)
    app.add_post_transform(BuiltinNames)
    return {"version": "1", "parallel_read_safe": True}
