"""MkDocs hook: one API reference page per public module of ``nnilc_opt``, generated at build time.

The package layout changes (modules become packages); the site follows it without edits. At
``on_config`` the package folder is walked with :func:`pkgutil.iter_modules` (the walk of
:func:`pkgutil.walk_packages`, without importing anything: no torch at build time), every module
whose dotted name has no component starting with ``_`` is kept, and the nav section titled
``API`` (under ``Reference``) gets one entry per module, nested as the packages are. ``on_files``
then adds the pages, each a single mkdocstrings directive ``::: nnilc_opt.X``. Nothing is written
to ``docs/``.

A top-level page of ``docs/`` that ``mkdocs.yml``'s nav does not name is added under ``Reference``
(:func:`unlisted_pages`), so a new page never breaks the strict build.

A package page documents what its ``__init__`` defines and lists what it re-exports (with a link
to where each name is documented), so an object is documented once, on its home module's page.
"""

from __future__ import annotations

import json
import pkgutil
import re
from dataclasses import dataclass
from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files

PACKAGE = "nnilc_opt"
API_DIR = "api"
NAV_SECTION = "API"
REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class ModuleEntry:
    name: str            # dotted name, e.g. nnilc_opt.laws.base
    is_package: bool

    @property
    def uri(self) -> str:
        parts = self.name.split(".")
        return "/".join([API_DIR, *parts, "index.md"] if self.is_package else [API_DIR, *parts[:-1], parts[-1] + ".md"])


def public_modules(root: Path = REPO / PACKAGE, prefix: str = PACKAGE) -> list[ModuleEntry]:
    """Every public module and package under ``root`` (sorted, packages before their modules)."""
    out = [ModuleEntry(prefix, True)]
    for info in sorted(pkgutil.iter_modules([str(root)]), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        name = f"{prefix}.{info.name}"
        if info.ispkg:
            out += public_modules(root / info.name, name)
        else:
            out.append(ModuleEntry(name, False))
    return out


def _nav_tree(entries: list[ModuleEntry], package: str) -> list:
    """Nav items for ``package``: its own page first, then modules and sub-packages (nested)."""
    items: list = [{package: next(e.uri for e in entries if e.name == package)}]
    depth = package.count(".") + 1
    for e in entries:
        if e.name.count(".") != depth or not e.name.startswith(package + "."):
            continue
        items.append({e.name: _nav_tree(entries, e.name)} if e.is_package else {e.name: e.uri})
    return items


def _find_section(nav: list, title: str) -> list | None:
    for item in nav:
        if isinstance(item, dict):
            for key, value in item.items():
                if key == title and isinstance(value, list):
                    return value
                if isinstance(value, list) and (found := _find_section(value, title)) is not None:
                    return found
    return None


def _page(entry: ModuleEntry) -> str:
    """Markdown of one API page."""
    lines = [f"::: {entry.name}"]
    if entry.is_package:
        exports = _reexports(entry.name)
        own = _own_members.get(entry.name, [])
        lines += ["    options:", "      show_submodules: false",
                  "      members: " + (json.dumps(own) if own else "false")]
        if exports:
            lines += ["", "## Re-exported names", "",
                      f"`from {entry.name} import NAME` also works for the names below; each is documented "
                      "on its home module's page.", "", "| name | documented in |", "|---|---|"]
            lines += [f'| <autoref identifier="{t}" optional><code>{n}</code></autoref> | `{t.rsplit(".", 1)[0]}` |'
                      for n, t in exports]
    return "\n".join(lines) + "\n"


_exports_cache: dict[str, list[tuple[str, str]]] = {}
_entries: list[ModuleEntry] = []
_own_members: dict[str, list[str]] = {}


def _reexports(package: str) -> list[tuple[str, str]]:
    """``(name, target path)`` for the public aliases of a package's ``__init__`` (static, via griffe)."""
    if not _exports_cache:
        import griffe

        pkg = griffe.load(PACKAGE, search_paths=[str(REPO)], resolve_aliases=True, resolve_external=False)

        def walk(mod):
            rows = []
            exported = set(mod.exports) if mod.exports is not None else None
            for name, member in mod.members.items():
                if name.startswith("_") or not member.is_alias:
                    continue
                if exported is not None and name not in exported:
                    continue
                target = member.target_path
                if not target.startswith(PACKAGE + ".") or any(p.startswith("_") for p in target.split(".")):
                    continue
                if _resolvable(member) and member.is_module:
                    continue  # a sub-module: it has its own page and nav entry
                rows.append((name, target))
            _exports_cache[mod.path] = sorted(rows)
            _own_members[mod.path] = [n for n, m in mod.members.items()
                                      if not n.startswith("_") and not m.is_alias and not m.is_module]
            for sub in mod.modules.values():
                if (sub.is_package or sub.is_subpackage) and not sub.name.startswith("_"):
                    walk(sub)

        walk(pkg)
    return _exports_cache.get(package, [])


def _resolvable(alias) -> bool:
    try:
        alias.final_target
    except Exception:
        return False
    return True


UNLISTED_SECTION = "Reference"


def _nav_paths(nav: list) -> set[str]:
    out: set[str] = set()
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            out |= _nav_paths(value)
        elif isinstance(value, str):
            out.add(value)
    return out


def unlisted_pages(docs_dir: Path, nav: list) -> list[dict[str, str]]:
    """Top-level pages of ``docs/`` the nav does not name, as ``{title: path}`` (title: first heading).

    A page another engineer adds appears in the site (under ``Reference``) instead of failing the
    strict build; ``mkdocs.yml`` gives it its proper place.
    """
    listed = _nav_paths(nav)
    out = []
    for page in sorted(docs_dir.glob("*.md")):
        if page.name in listed:
            continue
        heading = next((ln[2:].strip() for ln in page.read_text(encoding="utf-8").splitlines()
                        if ln.startswith("# ")), page.stem)
        out.append({heading.replace("`", ""): page.name})
    return out


def on_config(config: MkDocsConfig) -> MkDocsConfig:
    _exports_cache.clear()
    _own_members.clear()
    entries = public_modules()
    _entries[:] = entries
    extra = unlisted_pages(Path(config["docs_dir"]), config["nav"])
    if extra:
        reference = _find_section(config["nav"], UNLISTED_SECTION)
        if reference is None:
            config["nav"].extend(extra)
        else:  # before the API section, which stays last
            at = next((i for i, item in enumerate(reference) if isinstance(item, dict) and NAV_SECTION in item),
                      len(reference))
            reference[at:at] = extra
    section = _find_section(config["nav"] or [], NAV_SECTION)
    tree = _nav_tree(entries, PACKAGE)
    if section is None:
        config["nav"].append({NAV_SECTION: tree})
    else:
        section.extend(tree)
    return config


README_URI = "readme.md"


def readme_page(text: str) -> str:
    """The repository's README as a site page: its ``docs/...`` links made relative to the site."""
    return re.sub(r"\]\(docs/", "](", text)


def on_files(files: Files, config: MkDocsConfig) -> Files:
    for entry in _entries:
        files.append(File.generated(config, entry.uri, content=_page(entry)))
    files.append(File.generated(config, README_URI, content=readme_page((REPO / "README.md").read_text())))
    return files


_FENCE = re.compile(r"^[ \t]*(`{3,}|~{3,}).*?^[ \t]*\1[ \t]*$", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"(?<![`\w\[])`(?P<code>[^`\n]+)`(?![`\]])")


def _link_code_spans(markdown: str, page_uri: str, doc_pages: set[str]) -> str:
    """Code spans that name a docs page, a module file or a public object become links.

    `` `docs/notation.md` `` links the page; `` `nnilc_opt/rig/identify.py` `` and
    `` `nnilc_opt.lifted.ToeplitzOperator` `` link the API page (an *optional* autoref: a name that
    has no API entry stays plain code). Code fences and existing links are left alone.
    """
    up = "../" * page_uri.count("/")
    modules = {e.name for e in _entries}

    def span(m: re.Match) -> str:
        code = m.group("code").strip()
        target = code.split("#")[0]
        if target.startswith("docs/") and target[5:] in doc_pages and target[5:] != page_uri:
            return f"[{m.group(0)}]({up}{code[5:]})"
        if re.fullmatch(r"nnilc_opt(/\w+)*(\.py|/)", target):
            dotted = target.removesuffix(".py").rstrip("/").replace("/", ".").removesuffix(".__init__")
            if dotted in modules:
                return f'<autoref identifier="{dotted}" optional><code>{code}</code></autoref>'
        if re.fullmatch(r"nnilc_opt(\.\w+)+", code):
            return f'<autoref identifier="{code}" optional><code>{code}</code></autoref>'
        return m.group(0)

    def prose(text: str) -> str:  # headings keep plain code (their anchors and the TOC stay clean)
        return "\n".join(ln if ln.lstrip().startswith("#") else _CODE_SPAN.sub(span, ln) for ln in text.split("\n"))

    out, last = [], 0
    for fence in _FENCE.finditer(markdown):
        out += [prose(markdown[last:fence.start()]), fence.group(0)]
        last = fence.end()
    out.append(prose(markdown[last:]))
    return "".join(out)


def on_page_markdown(markdown: str, page, config: MkDocsConfig, files: Files) -> str:
    """Rewrite links for the site (the sources are not touched).

    Links to ``../README.md`` point at the README's page; code spans naming a page, a module or
    an object become links (:func:`_link_code_spans`).
    """
    uri = page.file.src_uri
    if uri.startswith(API_DIR + "/"):
        return markdown
    depth = uri.count("/")
    markdown = markdown.replace("](" + "../" * (depth + 1) + "README.md", "](" + "../" * depth + README_URI)
    doc_pages = {f.src_uri for f in files.documentation_pages()}
    return _link_code_spans(markdown, uri, doc_pages)
