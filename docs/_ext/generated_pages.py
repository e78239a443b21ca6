"""Pages the docs build generates from committed files, so a regenerated report updates its page.

At ``builder-inited``:

- ``docs/results/generated/<study>.md`` for every ``results/<study>/`` holding Markdown: the hand-written reading
  ``docs/results/readings/<study>.md`` (if any), then the committed ``summary.md`` and the folder's other ``*.md``
  files (headings moved under the page's, relative links made into paths or links to sibling pages), then every
  PNG of the folder (copied beside the page);
- ``docs/notebooks/*.ipynb`` and ``NOTATION.md``: copies of ``notebooks/``, rendered with their stored outputs.

A file is written only when its content changed, so an unchanged input keeps Sphinx's incremental build.
"""

from __future__ import annotations

import functools
import re
import shutil
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
RESULTS = ROOT / "results"
NOTEBOOKS = ROOT / "notebooks"
GENERATED = DOCS / "results" / "generated"
READINGS = DOCS / "results" / "readings"

_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^\s*(```|~~~)")


def study_folders() -> list[Path]:
    """The committed result folders that get a page: those under ``results/`` holding a Markdown file.

    Returns
    -------
    list of pathlib.Path
        Sorted by name; ``results/runs`` (the run store) is never one.
    """
    return sorted(p for p in RESULTS.iterdir() if p.is_dir() and p.name != "runs" and any(p.glob("*.md")))


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` only if it differs (atomically: a temporary file, then a rename)."""
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _copy(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` only if their bytes differ."""
    if dst.exists() and dst.read_bytes() == src.read_bytes():
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dst)


def _relink(text: str, folder: Path, pages: set[str]) -> str:
    """Make the relative links of a committed report valid on its page.

    ``folder`` is where the text's relative links start (a result folder, or the repository root for a reading).
    A link to a result folder with a page links to that page; an image of a result folder points at its copy
    beside the pages; any other relative target (a CSV, a run folder) becomes its repository path in code.
    """

    def repl(match: re.Match[str]) -> str:
        bang, label, target = match.groups()
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            return match.group(0)
        resolved = (folder / target).resolve()
        try:
            rel = resolved.relative_to(ROOT).as_posix()
        except ValueError:
            rel = target
        if resolved.parent == RESULTS and resolved.name in pages:
            return f"[{label}]({resolved.name}.md)"
        if bang and resolved.parent.parent == RESULTS and resolved.suffix == ".png":
            return f"![{label}]({resolved.parent.name}/{resolved.name})"
        shown = label if label and label.strip("`") != rel else ""
        return f"{shown} (`{rel}`)" if shown else f"`{rel}`"

    return _LINK.sub(repl, text)


def _shift_headings(text: str, by: int, drop_title: bool) -> str:
    """Move every Markdown heading ``by`` levels down (outside code fences); drop the first ``#`` title."""
    out: list[str] = []
    fenced = False
    dropped = not drop_title
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
        elif not fenced and re.match(r"^#{1,6} ", line):
            if not dropped and line.startswith("# "):
                dropped = True
                continue
            hashes, rest = line.split(" ", 1)
            line = "#" * min(6, len(hashes) + by) + " " + rest
        out.append(line)
    return "\n".join(out).strip() + "\n"


def study_page(folder: Path, pages: set[str]) -> str:
    """The Markdown of one study's results page.

    Parameters
    ----------
    folder : pathlib.Path
        ``results/<study>``.
    pages : set of str
        The names of every result folder with a page (for links between them).

    Returns
    -------
    str
        The page: title, reading, committed report, figures.
    """
    name = folder.name
    parts = [f"# {name}\n"]
    parts.append(
        f"Generated at build time from the committed `results/{name}/` (its Markdown files and figures): "
        "regenerating the report updates this page.\n"
    )
    reading = READINGS / f"{name}.md"
    if reading.exists():
        text = _relink(reading.read_text(encoding="utf-8"), ROOT, pages)
        parts.append("## Reading\n\n" + _shift_headings(text, 1, True))
    files = sorted(folder.glob("*.md"), key=lambda p: (p.name != "summary.md", p.name))
    for i, md in enumerate(files):
        text = _relink(md.read_text(encoding="utf-8"), folder, pages)
        title = "The committed report (`summary.md`)" if md.name == "summary.md" else f"`{md.name}`"
        if i == 1 or (i == 0 and md.name != "summary.md"):
            parts.append("## Other files of the report\n")
        level = 2 if md.name == "summary.md" else 3
        parts.append("#" * level + f" {title}\n\n" + _shift_headings(text, level - 1, True))
    figures = sorted(folder.glob("*.png"))
    if figures:
        parts.append("## Figures\n")
        for png in figures:
            parts.append(f"`{png.name}`\n\n![{png.stem}]({name}/{png.name})\n")
    return "\n".join(parts)


def generate(app: Any = None) -> None:
    """Write the generated pages and copies (the ``builder-inited`` hook; also callable without Sphinx)."""
    folders = study_folders()
    pages = {f.name for f in folders}
    for folder in folders:
        _write(GENERATED / f"{folder.name}.md", study_page(folder, pages))
        for png in folder.glob("*.png"):
            _copy(png, GENERATED / folder.name / png.name)
    for stale in GENERATED.glob("*.md"):
        if stale.stem not in pages:
            stale.unlink()
    for src in [*NOTEBOOKS.glob("*.ipynb"), NOTEBOOKS / "NOTATION.md"]:
        _copy(src, DOCS / "notebooks" / src.name)


_OPAQUE_DEFAULT = re.compile(r"<[^<>]*>")
_INLINE_LITERAL = re.compile(r"(``.+?``|`[^`]+`)")
_BARS = re.compile(r"(?<![\\\w])\|([^|\s][^|]*?)\|(?!\w)")


def plain_signature(app: Any, what: str, name: str, obj: Any, options: Any, signature: str | None,
                    return_annotation: str | None) -> tuple[str | None, str | None]:
    """Show a default whose repr is not Python (``<factory>``, ``<function f at 0x..>``) as ``...``.

    Sphinx cannot parse such a signature and falls back to splitting it on commas, which breaks its type
    annotations into references to nothing (``dict[str``).
    """
    if signature:
        signature = _OPAQUE_DEFAULT.sub("...", signature)
    return signature, return_annotation


def absolute_bars(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """Read ``|x|`` in a docstring's text as an absolute value, not as a reST substitution.

    The project's docstrings write norms and absolute values as ``|x|`` and define no substitutions; inside
    inline literals and on table lines nothing changes.
    """
    for i, line in enumerate(lines):
        bare = line.strip()
        if "|" not in line or bare.startswith("+") or (bare.startswith("|") and bare.endswith("|")):
            continue
        pieces = _INLINE_LITERAL.split(line)
        lines[i] = "".join(p if j % 2 else _BARS.sub(r"\|\1\|", p) for j, p in enumerate(pieces))


def setup(app: Any) -> dict[str, Any]:
    """Register the hook with Sphinx."""
    app.connect("builder-inited", generate)
    app.connect("builder-inited", generate_api)
    app.connect("missing-reference", resolve_reference)
    app.connect("autodoc-process-signature", plain_signature)
    app.connect("autodoc-process-docstring", absolute_bars, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}


#: The packages of the API reference, in the order of the pages.
PACKAGES = ("mpc_bridge", "linear_mpc", "learned_mpc", "studies")


def public_modules(package: str) -> list[str]:
    """The package and every module under it that declares ``__all__`` (names starting with ``_`` excluded).

    Parameters
    ----------
    package : str
        One of :data:`PACKAGES`.

    Returns
    -------
    list of str
        Dotted module names, the package first, then sorted.
    """
    base = ROOT / package
    found = []
    for path in sorted(base.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        if any(part.startswith("_") for part in rel.parts if part != "__init__"):
            continue
        if not re.search(r"^__all__\s*=", path.read_text(encoding="utf-8"), re.M):
            continue
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        found.append(".".join(parts))
    return sorted(found, key=lambda m: (m != package, m))


def api_page(package: str, seen: dict[int, str]) -> str:
    """The Markdown of one package's API page: each public module's ``__all__``, each object once.

    An object that a package re-exports is documented where users import it (the package) and only named on
    the module that defines it. ``seen`` maps the id of each object documented so far to its documented name.
    """
    import importlib

    lines = [f"# `{package}`\n"]
    for mod_name in public_modules(package):
        module = importlib.import_module(mod_name)
        names = list(getattr(module, "__all__", []))
        own, elsewhere = [], []
        for name in names:
            if not hasattr(module, name):  # a name __all__ promises and the module lacks: nothing to document
                continue
            obj = getattr(module, name)
            key = id(obj)
            if not isinstance(obj, (bool, int, float, str, type(None))):
                if key in seen:
                    elsewhere.append((name, seen[key]))
                    continue
                seen[key] = f"{mod_name}.{name}"
                code = isinstance(obj, type) or callable(obj)
                owner = (getattr(obj, "__module__", None) if code else None) or mod_name
                if code:
                    _CANONICAL.setdefault(f"{owner}.{getattr(obj, '__qualname__', name)}", seen[key])
                _DEFINED_IN.setdefault(seen[key], owner)
                _MODULES_OF.setdefault(name, set()).add(mod_name)
            own.append(name)
        lines.append(f"## `{mod_name}`\n")
        lines.append("```{eval-rst}")
        lines.append(f".. automodule:: {mod_name}")
        lines.append(f"   :members: {', '.join(own)}" if own else "   :no-members:")
        lines.append("```\n")
        if elsewhere:
            shown = ", ".join(f"{{py:obj}}`{name} <{where}>`" for name, where in elsewhere)
            lines.append(f"Also here: {shown} (documented above).\n")
    return "\n".join(lines)


def generate_api(app: Any = None) -> None:
    """Write ``docs/api/generated/<package>.md`` for every package of :data:`PACKAGES`."""
    seen: dict[int, str] = {}
    for package in PACKAGES:
        _write(DOCS / "api" / "generated" / f"{package}.md", api_page(package, seen))


#: documented name of each object, by its name in the module that defines it (filled by :func:`generate_api`)
_CANONICAL: dict[str, str] = {}
#: the module that defines each documented object, by its documented name
_DEFINED_IN: dict[str, str] = {}
#: the modules that document an object of each short name
_MODULES_OF: dict[str, set[str]] = {}


@functools.cache
def _assigned_on_self(cls: type) -> frozenset[str]:
    """The names a class's own source assigns or reads on ``self`` (empty for a class without Python source)."""
    import inspect

    try:
        return frozenset(re.findall(r"\bself\.(\w+)", inspect.getsource(cls)))
    except (OSError, TypeError):
        return frozenset()


def _instance_attribute(cls: Any, name: str) -> bool:
    """Whether instances of ``cls`` have an attribute ``name`` (annotated, in ``__slots__``, or set on ``self``)."""
    mro = [k for k in getattr(cls, "__mro__", ()) if k.__module__.split(".")[0] in PACKAGES]
    if any(name in getattr(k, "__annotations__", {}) or name in getattr(k, "__slots__", ()) for k in mro):
        return True
    return any(name in _assigned_on_self(k) for k in mro)


@functools.cache
def _importable(target: str, module: str | None) -> bool:
    """Whether ``target`` names existing code, read absolutely or inside ``module`` and its parents.

    The last part may also be an instance attribute of the class before it.
    """
    import importlib

    bases = [""]
    if module:
        parts = module.split(".")
        bases = [".".join(parts[:i]) + "." for i in range(len(parts), 0, -1)] + [""]
    for base in bases:
        dotted = (base + target).split(".")
        for cut in range(len(dotted) - 1, 0, -1):
            try:
                obj: Any = importlib.import_module(".".join(dotted[:cut]))
            except ImportError:
                continue
            rest = dotted[cut:]
            try:
                for attr in rest[:-1]:
                    obj = getattr(obj, attr)
            except AttributeError:
                break
            if hasattr(obj, rest[-1]) or (isinstance(obj, type) and _instance_attribute(obj, rest[-1])):
                return True
            break
    return False


def _documented(name: str) -> str:
    """The documented name of ``name`` given by the defining module (``linear_mpc.safety.SafetyFilter.filter`` ->
    ``linear_mpc.SafetyFilter.filter``); any other name as it is."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        documented = _CANONICAL.get(".".join(parts[:cut]))
        if documented:
            return ".".join([documented, *parts[cut:]])
    return name


def _by_suffix(env: Any) -> dict[str, list[str]]:
    """Every documented Python object by each dotted tail of its name (built once per set of objects)."""
    objects = env.get_domain("py").objects
    cached = getattr(env, "_mpc_bridge_suffixes", None)
    if cached is not None and cached[0] == len(objects):
        return cached[1]
    index: dict[str, list[str]] = {}
    for name, entry in objects.items():
        if getattr(entry, "aliased", False):  # a canonical alias of an object documented under another name
            continue
        parts = name.split(".")
        for i in range(len(parts)):
            index.setdefault(".".join(parts[i:]), []).append(name)
    env._mpc_bridge_suffixes = (len(objects), index)
    return index


def resolve_reference(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    """Resolve a Python cross-reference that Sphinx's own lookup missed (the ``missing-reference`` hook).

    A docstring names an object the way its own module sees it: ``LinearMPC`` inside ``linear_mpc.safety``,
    ``learned_mpc.buffer.ReplayBuffer`` for what the reference documents as ``learned_mpc.ReplayBuffer``. Such a
    name is linked to the documented object (by its defining module, or by a unique match of its last parts).
    A name that exists in the code but is not public (a module constant, a helper, a private class) is shown
    as text, unlinked. Anything else stays unresolved, so the nitpicky build fails on it.
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    domain = env.get_domain("py")
    objects = domain.objects
    candidates = [_documented(target)] if _documented(target) != target else _by_suffix(env).get(target, [])
    candidates = sorted({_documented(c) for c in candidates} & set(objects))
    if len(candidates) == 1:
        return domain.resolve_xref(env, node["refdoc"], app.builder, "obj", candidates[0], node, contnode)
    module = node.get("py:module")
    context = ".".join(p for p in (module, node.get("py:class")) if p)
    klass = node.get("py:class")
    homes = {_DEFINED_IN.get(context), *(_DEFINED_IN.get(f"{m}.{klass}") for m in _MODULES_OF.get(klass or "", ()))}
    homes = {module, *(h for h in homes if h)}
    if any(_importable(target, home) for home in homes):
        return contnode
    if klass and "." not in target and any(_importable(f"{klass}.{target}", home) for home in homes):
        return contnode
    return None
