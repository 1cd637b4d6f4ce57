"""Griffe extension: the reStructuredText parts of numpydoc docstrings, rewritten for Markdown.

The package's docstrings are numpydoc with reST markup, which mkdocstrings-python renders as
Markdown. Without this extension a reader sees ``.. math::`` and ``:func:`x``` verbatim. Loaded by
``mkdocs.yml`` (``plugins: mkdocstrings: handlers: python: options: extensions``); it runs once per
loaded package, after every module is visited, so cross-references resolve against the whole tree.

Rewrites (on the docstring text, before griffe parses its sections):

* ``.. math::`` blocks (indented body; blank lines separate equations, as in Sphinx) become one
  ``$$ ... $$`` block per equation (rendered by ``pymdownx.arithmatex`` and MathJax);
* ``:math:`x``` becomes ``\\(x\\)``;
* ``:class:`` / ``:func:`` / ``:meth:`` / ``:attr:`` / ``:mod:`` / ``:data:`` / ``:exc:`` /
  ``:obj:`` (``~`` shortens the title, ``title <target>`` names it) become *optional* autorefs:
  a link when the target has an API page, plain code otherwise, never a ``--strict`` warning;
* ``.. code-block:: lang`` and a paragraph ending in ``::`` (reST literal block) become fenced code;
* ```` `text <url>`_ ```` links become Markdown links; citations ``.. [1] ...`` become list items
  and their references ``[1]_`` plain ``[1]``;
* a ``a, b : type`` entry of a Parameters or Attributes section becomes one entry per name (each
  then shows its own default; see :func:`split_multi_name_entries`).

Nothing else is changed; the source files are not touched (the rewrite is in memory, per build).
"""

from __future__ import annotations

import html
import re
import textwrap
from typing import Any

import griffe

ROLES = ("class", "func", "meth", "attr", "mod", "data", "exc", "obj", "const", "type")
_ROLE = re.compile(r":(?:py:)?(?P<role>" + "|".join(ROLES) + r"):`(?P<body>[^`]+)`")
_MATH_ROLE = re.compile(r":math:`(?P<body>[^`]*)`")
_DIRECTIVE = re.compile(r"^(?P<indent>[ \t]*)\.\.[ \t]+(?P<name>math|code-block|code|sourcecode)::[ \t]*(?P<arg>.*)$")
_RST_LINK = re.compile(r"`(?P<text>[^`<]+?)\s*<(?P<url>[a-z]+://[^>]+)>`__?")
_FENCED = re.compile(r"(^[ \t]*```.*?^[ \t]*```[ \t]*$|^[ \t]*>>>.*?$)", re.MULTILINE | re.DOTALL)
_CITATION = re.compile(r"^(?P<indent>[ \t]*)\.\.[ \t]+\[(?P<label>[\w-]+)\][ \t]+(?P<text>.*)$")
_CITE_REF = re.compile(r"\[(?P<label>[\w-]+)\]_(?!\w)")
_OPTION = re.compile(r"^[ \t]*:[\w-]+:.*$")


def _indent_of(line: str) -> int:
    return len(line) - len(line.lstrip(" \t"))


def _block(lines: list[str], start: int, base: int) -> tuple[list[str], int]:
    """Lines of the indented body that begins at ``start`` (more indented than ``base``)."""
    body: list[str] = []
    i = start
    while i < len(lines):
        ln = lines[i]
        if ln.strip() and _indent_of(ln) <= base:
            break
        body.append(ln)
        i += 1
    while body and not body[-1].strip():
        body.pop()
        i -= 1
    return body, i


def rewrite_blocks(text: str) -> str:
    """Rewrite the block-level reST constructs (math, code-block, literal ``::``) of a docstring."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    in_fence = False
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
            out.append(line)
            i += 1
            continue
        if in_fence:
            out.append(line)
            i += 1
            continue
        m = _DIRECTIVE.match(line)
        if m:
            pad = m.group("indent")
            base = len(pad)
            j = i + 1
            while j < len(lines) and lines[j].strip() and _OPTION.match(lines[j]) and _indent_of(lines[j]) > base:
                j += 1  # directive options (:label:, :nowrap:, :linenos:)
            body, i = _block(lines, j, base)
            body_text = textwrap.dedent("\n".join(body)).strip("\n")
            if m.group("name") == "math":
                equations = [m.group("arg").strip()] if m.group("arg").strip() else []
                equations += [eq.strip() for eq in re.split(r"\n[ \t]*\n", body_text) if eq.strip()]
                for eq in equations:
                    out += ["", f"{pad}$$", *[f"{pad}{ln}" for ln in eq.splitlines()], f"{pad}$$", ""]
            else:
                lang = m.group("arg").strip()
                out += ["", f"{pad}```{lang}", *[f"{pad}{ln}" if ln else "" for ln in body_text.splitlines()],
                        f"{pad}```", ""]
            continue
        c = _CITATION.match(line)
        if c:  # ".. [2] R. E. Kalman, ..." -> a list item; its indented continuation lines follow
            out.append(f"{c.group('indent')}- **[{c.group('label')}]** {c.group('text')}")
            i += 1
            continue
        stripped = line.rstrip()
        if stripped.endswith("::") and not stripped.lstrip().startswith(".."):
            # reST literal block: "text::" (or a bare "::") then a blank line and an indented body
            j = i + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            base = _indent_of(line)
            if j > i + 1 and j < len(lines) and _indent_of(lines[j]) > base:
                body, end = _block(lines, j, base)
                head = stripped[:-2].rstrip()
                if head.strip():
                    out.append(head + ":" if not head.endswith(" ") else head)
                pad = line[:base]
                body_text = textwrap.dedent("\n".join(body)).strip("\n")
                out += ["", f"{pad}```text", *[f"{pad}{ln}" if ln else "" for ln in body_text.splitlines()],
                        f"{pad}```", ""]
                i = end
                continue
        out.append(line)
        i += 1
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


class Resolver:
    """Finds the full path of a cross-reference target named in a docstring."""

    def __init__(self, package: griffe.Module):
        self.by_name: dict[str, list[str]] = {}
        self._index(package)

    def _index(self, obj: griffe.Object) -> None:
        for member in obj.members.values():
            if member.is_alias:
                continue
            parts = member.path.split(".")
            for k in range(1, len(parts)):
                self.by_name.setdefault(".".join(parts[-k:]), []).append(member.path)
            if member.is_module or member.is_class:
                self._index(member)

    def __call__(self, obj: griffe.Object, target: str) -> str:
        target = target.lstrip(".").rstrip("()")
        if target.startswith("nnilc_opt"):
            return target
        head, _, rest = target.partition(".")
        scope: Any = obj
        while scope is not None:
            try:
                full = scope.resolve(head)
            except Exception:  # griffe raises NameResolutionError, aliases may raise others
                scope = scope.parent
                continue
            return f"{full}.{rest}" if rest else full
        candidates = self.by_name.get(target, [])
        if len(candidates) == 1:
            return candidates[0]
        return target


def rewrite_inline(text: str, resolve) -> str:
    """Rewrite the inline reST roles of a docstring (outside code fences)."""

    def role(m: re.Match) -> str:
        body = m.group("body").strip()
        title, target = body, body
        named = re.match(r"^(?P<title>.+?)\s*<(?P<target>[^>]+)>$", body)
        if named:
            title, target = named.group("title"), named.group("target")
        elif body.startswith("~"):
            target = body[1:]
            title = target.rstrip("()").split(".")[-1]
        if m.group("role") in ("func", "meth") and not title.endswith("()") and not named:
            title += "()"
        ident = resolve(target)
        return (f'<autoref identifier="{html.escape(ident, quote=True)}" optional>'
                f"<code>{html.escape(title)}</code></autoref>")

    def prose(part: str) -> str:
        part = _MATH_ROLE.sub(lambda m: r"\(" + m.group("body") + r"\)", part)
        part = _ROLE.sub(role, part)
        part = _CITE_REF.sub(lambda m: f"[{m.group('label')}]", part)
        return _RST_LINK.sub(lambda m: f"[{m.group('text')}]({m.group('url')})", part)

    # code fences (and doctest examples) are left as they are; roles may span lines
    pieces = _FENCED.split(text)
    return "".join(p if k % 2 else prose(p) for k, p in enumerate(pieces))


_MULTI_PARAM = re.compile(r"^(?P<indent>[ \t]*)(?P<names>\w+(?:,[ \t]*\w+)+)[ \t]*:[ \t]*(?P<type>.*)$")
_PARAM_SECTIONS = {"parameters", "other parameters", "attributes"}


def split_multi_name_entries(text: str) -> str:
    """``a, b : float`` entries of a Parameters / Attributes section become one entry per name.

    Griffe's numpydoc parser gives every name of such an entry the default of the first name that
    has one (``we, wdu, wu : float`` showed ``1.0`` for all three, though ``wdu`` is ``1e-4``); one
    entry per name, each with the shared description, shows each its own default.
    """
    lines = text.split("\n")
    out: list[str] = []
    section = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        if i + 1 < len(lines) and line.strip() and re.fullmatch(r"[ \t]*-{3,}[ \t]*", lines[i + 1]):
            section = line.strip().lower()
            out += [line, lines[i + 1]]
            i += 2
            continue
        m = _MULTI_PARAM.match(line) if section in _PARAM_SECTIONS else None
        if m:
            base = _indent_of(line)
            body, end = _block(lines, i + 1, base)
            for name in re.split(r",[ \t]*", m.group("names")):
                out.append(f"{m.group('indent')}{name} : {m.group('type')}".rstrip().removesuffix(" :"))
                out += body
            i = end
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


def rewrite(text: str, resolve=lambda target: target) -> str:
    """All rewrites; ``resolve(target) -> full path`` names the cross-reference targets."""
    return rewrite_inline(rewrite_blocks(split_multi_name_entries(text)), resolve)


class RstToMarkdown(griffe.Extension):
    """Rewrite every docstring of a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        resolver = Resolver(pkg)
        self._walk(pkg, resolver)

    def _walk(self, obj: griffe.Object, resolver: Resolver) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rewrite(obj.docstring.value, lambda t, o=obj: resolver(o, t))
        for member in obj.members.values():
            if not member.is_alias:
                self._walk(member, resolver)
