"""A griffe extension for the docs build: the package's Sphinx-style roles rendered as Markdown links.

The docstrings are Google style with Sphinx roles (``:class:`GHDBN```, ``:meth:`GHDBN.learn```,
``:mod:`.learning```, ``:func:`~ghdbn_torch.single_thread```). Markdown knows none of them, so this
extension rewrites each role, once the whole package is loaded, into an *optional* autorefs link: the
target is resolved the way Sphinx would (relative to the object, its class, its module and package,
then as an absolute path, a leading dot meaning the current package) and links to the API page that
renders it; a target the docs do not render (torch, a private helper) stays plain code, with no
warning. ``~`` keeps only the last name as the label; ``:role:`title <target>``` shows the title.
A paragraph ending in ``::`` (reST's literal block marker) ends in ``:`` instead, its indented
block already being a Markdown code block.

The package also documents parameters that share a meaning in one entry (``loc, scale: (D,) the
feature scaling``), which Google-style parsers read as one parameter named ``"loc, scale"``: such an
entry of an ``Args:``/``Attributes:`` section becomes one entry per name, each with the description.
"""
from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|meth|func|mod|attr|data|obj|exc|const):`(~?)([^`<>]+?)(?:\s*<([^`<>]+)>)?`")
LITERAL = re.compile(r"::$", re.MULTILINE)
SECTION = re.compile(r"^(\s*)(?:Args|Arguments|Parameters|Keyword Args|Other Parameters|Attributes):\s*$")
SHARED = re.compile(r"^(\s*)(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)+)(\s*\([^)]*\))?:(\s.*|)$")


def _lookup(root: griffe.Object, path: str) -> str | None:
    """The canonical path of ``path`` if the loaded package holds it, else None."""
    prefix = root.path + "."
    if path == root.path:
        return path
    if not path.startswith(prefix):
        return None
    try:
        found = root[path[len(prefix):]]
    except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return None
    if found.is_alias:
        try:
            return found.final_target.path
        except (griffe.AliasResolutionError, griffe.CyclicAliasError):
            return found.target_path
    return found.path


def _module(obj: griffe.Object) -> griffe.Object:
    return obj if obj.is_module else obj.module


def resolve(obj: griffe.Object, root: griffe.Object, target: str) -> str | None:
    """Where a role written in ``obj``'s docstring points, as the canonical path, or None."""
    if target.startswith("."):
        rest = target.lstrip(".")
        module = _module(obj)
        package = module if module.is_package else module.parent
        for _ in range(len(target) - len(rest) - 1):
            package = package.parent if package is not None and package.parent is not None else package
        bases = [package, module] if package is not None else [module]
        for base in bases:
            found = _lookup(root, f"{base.path}.{rest}")
            if found:
                return found
        return None
    head, _, tail = target.partition(".")
    scope: griffe.Object | None = obj
    while scope is not None:
        try:
            first = scope.resolve(head)
        except griffe.NameResolutionError:
            first = None
        if first:
            found = _lookup(root, f"{first}.{tail}" if tail else first)
            if found:
                return found
        found = _lookup(root, f"{scope.path}.{target}")
        if found:
            return found
        scope = scope.parent
    return _lookup(root, target)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def split_shared(text: str) -> str:
    """Each ``a, b: description`` entry of an argument or attribute section as one entry per name."""
    lines, out, i = text.splitlines(), [], 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        i += 1
        head = SECTION.match(line)
        if not head:
            continue
        entry_indent = None
        while i < len(lines) and (not lines[i].strip() or _indent(lines[i]) > len(head.group(1))):
            line = lines[i]
            if not line.strip():
                out.append(line)
                i += 1
                continue
            if entry_indent is None:
                entry_indent = _indent(line)
            shared = SHARED.match(line) if _indent(line) == entry_indent else None
            if not shared:
                out.append(line)
                i += 1
                continue
            block = [line]
            i += 1
            while i < len(lines) and lines[i].strip() and _indent(lines[i]) > entry_indent:
                block.append(lines[i])
                i += 1
            indent, names, kind, rest = shared.group(1), shared.group(2), shared.group(3) or "", shared.group(4)
            for name in (n.strip() for n in names.split(",")):
                out.append(f"{indent}{name}{kind}:{rest}")
                out.extend(block[1:])
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


def rewrite(obj: griffe.Object, root: griffe.Object, text: str) -> str:
    """``text`` with every role turned into an optional autoref (or plain code) and ``::`` into ``:``."""
    def one(match: re.Match[str]) -> str:
        short, target = match.group(1) == "~", match.group(2).strip()
        label = target.rsplit(".", 1)[-1] if short else target
        if match.group(3):  # :role:`title <target>`
            label, target = target, match.group(3).strip()
        found = resolve(obj, root, target)
        if found is None:
            return f"`{label}`"
        return f'<autoref identifier="{found}" optional><code>{label}</code></autoref>'

    return split_shared(LITERAL.sub(":", ROLE.sub(one, text)))


class SphinxRoles(griffe.Extension):
    """Rewrites the Sphinx roles of every docstring in a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        """Visit every object of the package once it is fully loaded, so that any target resolves."""
        stack: list[griffe.Object] = [pkg]
        seen: set[str] = set()
        while stack:
            obj = stack.pop()
            if obj.path in seen:
                continue
            seen.add(obj.path)
            if obj.docstring is not None:
                obj.docstring.value = rewrite(obj, pkg, obj.docstring.value)
            stack.extend(member for member in obj.members.values() if not member.is_alias)
