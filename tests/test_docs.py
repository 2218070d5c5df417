"""The documentation holds together on a fresh clone: every relative link and image in
README.md and docs/*.md names a file or folder of the repository, and README.md stays a short
user's guide (the speed story lives in docs/performance.md)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 250

#: Inline links and images, ``[text](target)`` and ``![alt](target "title")``.
INLINE = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
#: Reference definitions, ``[name]: target``.
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
CODE_SPAN = re.compile(r"`[^`\n]*`")
EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")  # http:, https:, mailto:, ...


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def links(text: str) -> list[str]:
    """The link and image targets of a Markdown text, outside code blocks and code spans."""
    kept, in_code, previous_blank = [], False, True
    for line in FENCE.sub("", text).splitlines():
        # an indented code block starts after a blank line (else it continues a list item)
        in_code = line.startswith("    ") and (in_code or previous_blank)
        previous_blank = not line.strip()
        if not in_code:
            kept.append(line)
    text = CODE_SPAN.sub("", "\n".join(kept))
    return INLINE.findall(text) + REFERENCE.findall(text)


def local_target(target: str) -> str | None:
    """The path part of a relative link; None for an external link or a bare anchor."""
    if EXTERNAL.match(target) or target.startswith("#"):
        return None
    path = unquote(target.split("#", 1)[0].split("?", 1)[0])
    return path or None


def tracked_or_present(path: Path) -> bool:
    """Whether ``path`` is in the repository: present and not ignored by git (an ignored
    file exists here but not in a fresh clone)."""
    if not path.exists():
        return False
    try:
        ignored = subprocess.run(["git", "check-ignore", "-q", str(path)], cwd=ROOT,
                                 capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return True  # no git here: existence is all that can be checked
    return ignored.returncode != 0


def test_link_parsing():
    text = ("[a](docs/x.md) ![b](img.png \"t\") [c](#anchor) [d](https://e.org/f) "
            "`[e](not/a/link)`\n\n    [f](indented/code)\n[g]: ref/target.md\n"
            "```\n[h](fenced)\n```\n[i](docs/y.md#part)\n- item\n    [j](list/more.md)")
    found = [local_target(t) for t in links(text)]
    assert [t for t in found if t] == ["docs/x.md", "img.png", "docs/y.md", "list/more.md",
                                       "ref/target.md"]


@pytest.mark.parametrize("doc", doc_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc: Path):
    missing = []
    for target in links(doc.read_text(encoding="utf-8")):
        path = local_target(target)
        if path is None:
            continue
        resolved = (doc.parent / path).resolve()
        if not resolved.is_relative_to(ROOT) or not tracked_or_present(resolved):
            missing.append(target)
    assert not missing, (f"{doc.relative_to(ROOT)} links to what is not in the repository "
                         f"(missing or git-ignored): {', '.join(missing)}")


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n < README_MAX_LINES, (f"README.md has {n} lines; keep it under {README_MAX_LINES} "
                                  "and put the details in docs/")
