"""The repository stands alone: no tracked file cites a path outside it; citations of docs/model.md land.

Docstrings, docs and scenario files once pointed at reference files kept beside the project,
which a clone does not have. The model's equations and our decisions now live in docs/model.md;
these tests read every file ``git ls-files`` lists.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Spelled in pieces so that this file does not match itself.
OUTSIDE = [
    "reference/" + "model.md",
    "reference/" + "validation.md",
    "reference/" + "can.md",
    "STYLE" + ".md",
    "../" + "shared",
    "shared " + "reference",
    "/" + "work/",
    "/" + "root/",
]


def tracked_text_files() -> dict[str, str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    names = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
    ).stdout.split(b"\0")
    files = {}
    for name in filter(None, names):
        path = ROOT / name.decode()
        try:
            files[name.decode()] = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError):  # figures; a file deleted but not yet staged
            continue
    return files


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def model_sections() -> tuple[set[str], set[str]]:
    """The section numbers (``6.4``) and the anchors of docs/model.md."""
    numbers, anchors = set(), set()
    for line in (ROOT / "docs" / "model.md").read_text(encoding="utf-8").splitlines():
        m = re.match(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", line)
        if m:
            numbers.add(m[1])
        if line.startswith("#"):
            anchors.add(slug(line.lstrip("#")))
    return numbers, anchors


def test_no_tracked_file_cites_a_path_outside_the_repository():
    files = tracked_text_files()
    assert "docs/model.md" in files and len(files) > 50
    hits = [
        f"{name}:{n}: {pattern}"
        for name, text in files.items()
        for n, line in enumerate(text.splitlines(), 1)
        for pattern in OUTSIDE
        if pattern in line
    ]
    assert hits == []


def test_every_section_cited_of_docs_model_md_exists():
    numbers, _ = model_sections()
    assert {"2", "4", "5", "6.1", "6.2", "6.3", "6.4", "6.5", "6.6", "6.7", "7", "7.3"} <= numbers
    cited = []
    for name, text in tracked_text_files().items():
        for m in re.finditer(r"model\.md\)? §(\d+(?:\.\d+)?)(?:-(\d+(?:\.\d+)?))?", text):
            cited += [(name, s) for s in m.groups() if s]
    assert len(cited) > 50
    assert [c for c in cited if c[1] not in numbers] == []


def test_every_link_to_an_anchor_of_docs_model_md_exists():
    _, anchors = model_sections()
    links = [
        (name, m[1])
        for name, text in tracked_text_files().items()
        for m in re.finditer(r"model\.md#([\w\-]+)\)", text)
    ]
    assert len(links) >= 4
    assert [link for link in links if link[1] not in anchors] == []


def test_docs_model_md_writes_out_the_equations_the_code_numbers():
    """Every equation number a plant_model docstring gives (Eqs. 6-34) is written out in docs/model.md."""
    text = (ROOT / "docs" / "model.md").read_text(encoding="utf-8")
    code = "".join(p.read_text(encoding="utf-8") for p in (ROOT / "plant_model").glob("*.py"))
    used = {int(n) for n in re.findall(r"Eqs?\. (\d+)", code) if 6 <= int(n) <= 34}
    assert len(used) > 15
    written = {6}  # the display formula of §2, "Eq. 6:"
    for groups in re.findall(r"\(Eq\. (\d+)\)|^\| (\d+)(?:, (\d+))? \|", text, re.M):
        written |= {int(g) for g in groups if g}
    assert sorted(used - written) == []


def test_every_relative_link_of_the_markdown_files_lands():
    """Each ``[text](path)`` and ``![alt](path)`` of a tracked Markdown file names a tracked file or
    folder, and its ``#anchor`` (``(#anchor)`` alone: the same file) a heading of that file."""
    files = tracked_text_files()
    markdown = {name: text for name, text in files.items() if name.endswith(".md")}
    tracked_dirs = {str(Path(name).parent) for name in files}
    names = set(files) | {
        line.decode()
        for line in subprocess.run(
            ["git", "ls-files", "-z", "*.png"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout.split(b"\0")
        if line
    }

    def anchors(name: str) -> set[str]:
        fenced, out = False, set()
        for line in markdown[name].splitlines():
            fenced ^= line.startswith("```")
            if not fenced and re.match(r"^#{1,6} ", line):
                out.add(slug(line.lstrip("#")))
        return out

    links, broken = 0, []
    for name, text in markdown.items():
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...
                continue
            links += 1
            path, _, anchor = target.partition("#")
            resolved = name if not path else os.path.normpath(os.path.join(os.path.dirname(name), path))
            if resolved not in names and resolved.rstrip("/") not in tracked_dirs:
                broken.append(f"{name}: {target} (no such file)")
            elif anchor and resolved in markdown and anchor not in anchors(resolved):
                broken.append(f"{name}: {target} (no such heading)")
    assert links >= 5
    assert broken == []
