"""Build helpers of the user guide (mkdocs.yml loads this file twice: as MkDocs hooks, and its
``DocstringMarkup`` class as a griffe extension of mkdocstrings).

* Pages link to repository files outside ``docs/`` by their path on GitHub
  (``../benches/RESULTS.md``), so that the links also work when the Markdown is read there. The
  site has those files as pages of their own (``REPOSITORY_PAGES``), and links to them are
  rewritten to the pages, anchors included, so that ``--strict`` checks them.
* A table cell's code span holds a pipe as ``\\|`` (GitHub's rule); the site shows ``|``.
  Lists are read as GitHub reads them (no blank line needed above, nesting by 2 spaces).
* The package's docstrings are plain text with ``double backticks``, Sphinx roles
  (``:func:`name```) and a few reStructuredText tables. ``DocstringMarkup`` turns the roles into
  code spans and the tables into Markdown tables, so that the reference renders cleanly.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

#: Repository files (relative to the root) that the site shows as pages, and their pages.
REPOSITORY_PAGES = {
    "benches/RESULTS.md": "results.md",
    "ARCHITECTURE.md": "architecture.md",
}
ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\]\(([^)\s#]+\.md)(#[^)\s]*)?\)")


# -- MkDocs hooks ----------------------------------------------------------------------------
def on_files(files, config):
    from mkdocs.structure.files import File

    for source, page in REPOSITORY_PAGES.items():
        text = (ROOT / source).read_text(encoding="utf-8")
        note = f"\n\n*This page is the repository file `{source}`, as it stands.*\n"
        first, _, rest = text.partition("\n")
        files.append(File.generated(config, page, content=f"{first}{note}\n{rest}"))
    return files


def on_page_markdown(markdown, page, config, files):
    """``](../benches/RESULTS.md#x)`` on a page in ``docs/`` becomes a link to its site page."""
    here = posixpath.dirname(page.file.src_uri)

    def rewrite(match):
        target, anchor = match.group(1), match.group(2) or ""
        resolved = posixpath.normpath(posixpath.join("docs", here, target))
        page_uri = REPOSITORY_PAGES.get(resolved)
        if page_uri is None:
            return match.group(0)
        return f"]({posixpath.relpath(page_uri, here or '.')}{anchor})"

    markdown = TABLE_ROW.sub(_unescape_code_pipes, LINK.sub(rewrite, markdown))
    return github_lists(markdown)


LIST_ITEM = re.compile(r"^( *)([-*+]|\d+[.)])( {1,4})\S")
FENCE = re.compile(r"^ *(`{3,}|~{3,})")


def github_lists(markdown: str) -> str:
    """Lists as GitHub reads them, rewritten for Python-Markdown. GitHub starts a list right
    below a paragraph line, nests an item indented to its parent's text, and continues an item
    with lines indented to its text; Python-Markdown needs a blank line above a list and 4
    spaces per level. Lines inside a fence move with the fence."""
    out: list[str] = []
    stack: list[tuple[int, int]] = []  # open items: (column of their text as written, level)
    fence, shift = None, 0
    previous, block = "", None
    for line in markdown.split("\n"):
        if fence is not None:  # inside fenced code: moved as its opening line was
            if line.strip().startswith(fence):
                fence = None
            out.append(" " * shift + line if shift > 0 and line.strip() else line)
            previous = line
            continue
        indent = len(line) - len(line.lstrip(" "))
        moved_by = 0
        item = LIST_ITEM.match(line)
        opening = FENCE.match(line)
        if not line.strip():
            block = None  # what the block after a blank line starts with
        elif block is None:
            block = "item" if item and not opening else "text"
        if item and not opening:
            text_column = indent + len(item.group(2)) + len(item.group(3))
            if (
                previous.strip()
                and not previous.lstrip().startswith("|")
                and (not stack or block == "text")
            ):  # a list right below a paragraph line, or an item below an item's paragraph
                out.append("")  # (Python-Markdown would read it as part of the paragraph)
                block = "item"
            while stack and indent < stack[-1][0]:
                stack.pop()
            level = stack[-1][1] + 4 if stack else indent
            stack.append((text_column, level))
            line = " " * level + line.lstrip(" ")
        elif stack and line.strip():
            if indent == 0 and not previous.strip():
                stack = []  # a paragraph after a blank line ends the list
            else:
                owner = next((s for s in reversed(stack) if indent >= s[0]), None)
                if owner is not None:  # the item's text continues: 4 spaces past its level
                    moved = owner[1] + 4 + indent - owner[0]
                    line = " " * moved + line.lstrip(" ")
                    moved_by = moved - indent
        if opening:
            fence, shift = opening.group(1), moved_by
        out.append(line)
        previous = line
    return "\n".join(out)


TABLE_ROW = re.compile(r"^ *\|.*\|[ \t]*$", re.M)
CODE_SPAN = re.compile(r"(`+)(.+?)\1")


def _unescape_code_pipes(row) -> str:
    """GitHub needs ``\\|`` for a pipe inside a code span of a table cell and shows it as ``|``;
    Python-Markdown keeps the backslash but needs no escape there."""
    return CODE_SPAN.sub(lambda m: m.group(0).replace("\\|", "|"), row.group(0))


# -- griffe extension: docstring markup ------------------------------------------------------
ROLE = re.compile(r":(?:func|class|meth|mod|attr|data|exc|obj):`(~?)([^`]+)`")
BORDER = re.compile(r"^(\s*)(=+)((?: +=+)+)\s*$")


def _role(match) -> str:
    short, target = match.group(1), match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def _columns(border: str) -> list[tuple[int, int]]:
    return [(m.start(), m.end()) for m in re.finditer(r"=+", border)]


def _cells(line: str, spans) -> list[str]:
    cells = []
    for i, (start, _end) in enumerate(spans):
        stop = spans[i + 1][0] if i + 1 < len(spans) else len(line)
        cells.append(line[start:stop].strip())
    return cells


def _table(lines: list[str], spans) -> list[str]:
    """A reStructuredText simple table (its lines between the borders) as Markdown rows; a row
    whose first cell is empty continues the row above."""
    rows: list[list[str]] = []
    for line in lines:
        cells = _cells(line, spans)
        if not any(cells):
            continue
        if rows and not cells[0]:
            rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells)]
        else:
            rows.append(cells)
    return ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows]


def rst_tables_to_markdown(text: str) -> str:
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = BORDER.match(lines[i])
        borders = []
        if m:
            borders = [j for j in range(i, len(lines)) if BORDER.match(lines[j])][:3]
        if len(borders) == 3 and borders[0] == i:
            spans = _columns(lines[i])
            indent = m.group(1)
            head = _table(lines[borders[0] + 1 : borders[1]], spans)
            body = _table(lines[borders[1] + 1 : borders[2]], spans)
            out += ["", *(indent + row for row in head)]
            out.append(indent + "|" + " --- |" * len(spans))
            out += [indent + row for row in body] + [""]
            i = borders[2] + 1
            continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


UNDERLINE = re.compile(r"^-{3,}$")


def numpy_sections(text: str) -> str:
    """numpydoc sections (``Parameters`` over a line of dashes, then ``name : type`` items with
    indented descriptions, up to the first blank line) as a bold title and a Markdown list."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        title = lines[i].strip()
        if title and i + 1 < len(lines) and UNDERLINE.match(lines[i + 1].strip()):
            items: list[list] = []
            i += 2
            while i < len(lines) and lines[i].strip():
                if not lines[i].startswith(" ") or not items:
                    items.append([lines[i].strip(), []])
                else:
                    items[-1][1].append(lines[i].strip())
                i += 1
            out += ["", f"**{title}**", ""]
            for head, description in items:
                names, _, kind = head.partition(" : ")
                item = "- " + ", ".join(f"`{n.strip()}`" for n in names.split(","))
                kind = kind.strip()
                if kind:  # a code span, unless the type holds code spans of its own
                    item += f" ({kind})" if "`" in kind else f" (`{kind}`)"
                if description:
                    item += ": " + " ".join(description)
                out.append(item)
            out.append("")
            continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


#: A docstring line that starts with ">" continues the line above (it would open a quote).
QUOTE_START = re.compile(r"(?<=\S)\n\s*(?=>)")


def clean(text: str) -> str:
    text = QUOTE_START.sub(" ", text)
    return ROLE.sub(_role, numpy_sections(rst_tables_to_markdown(text)))


try:
    import griffe
except ImportError:  # MkDocs loads this file as hooks too; griffe is there with mkdocstrings
    griffe = None

if griffe is not None:

    class DocstringMarkup(griffe.Extension):
        """Sphinx roles and reStructuredText tables of rcmdp's docstrings, as Markdown."""

        def on_package(self, *, pkg, **kwargs) -> None:
            seen = set()

            def visit(obj) -> None:
                if id(obj) in seen:
                    return
                seen.add(id(obj))
                if obj.docstring is not None:
                    obj.docstring.value = clean(obj.docstring.value)
                for member in obj.members.values():
                    if not member.is_alias:
                        visit(member)

            visit(pkg)
