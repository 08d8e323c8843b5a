"""The README's shell and Python examples, read as the tests run them.

Every fenced `sh`, `bash` or `python` block in README.md is preceded by a comment naming how it is
tested: `<!-- test: MODE -->`. tests/test_readme.py runs the modes it knows and checks that each
other mode names a test file that reads its blocks through `blocks(MODE)`.
"""

import re
from dataclasses import dataclass
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"
RUNNABLE = ("sh", "bash", "python")
TAG = re.compile(r"<!--\s*test:\s*(?P<mode>[\w./:-]+)\s*-->")
FENCE = re.compile(r"^\s*(?:```|~~~)(?P<lang>\S*)\s*$")


@dataclass(frozen=True)
class Block:
    """One fenced example of the README: its language, test mode, first line number and text."""

    lang: str
    mode: str | None
    line: int
    text: str


def all_blocks(text: str | None = None) -> list[Block]:
    """Every fenced block of the README (runnable or not), in order."""
    lines = (README.read_text() if text is None else text).splitlines()
    found: list[Block] = []
    index = 0
    mode = None
    while index < len(lines):
        tag = TAG.fullmatch(lines[index].strip())
        if tag:
            mode = tag["mode"]
            index += 1
            continue
        fence = FENCE.match(lines[index])
        if fence is None:
            if lines[index].strip():
                mode = None  # a tag belongs to the block right after it
            index += 1
            continue
        start = index + 1
        index = start
        while index < len(lines) and not FENCE.match(lines[index]):
            index += 1
        found.append(Block(fence["lang"], mode, start + 1, "\n".join(lines[start:index]) + "\n"))
        mode = None
        index += 1
    return found


def runnable_blocks() -> list[Block]:
    """The blocks a reader would run: shell and Python."""
    return [block for block in all_blocks() if block.lang in RUNNABLE]


def blocks(mode: str) -> list[Block]:
    """The runnable blocks tagged with this mode, in README order (at least one)."""
    chosen = [block for block in runnable_blocks() if block.mode == mode]
    if not chosen:
        raise LookupError(f"README.md has no block tagged <!-- test: {mode} -->")
    return chosen


def substitute(chosen: list[Block], replacements: dict[str, str]) -> list[str]:
    """The blocks' texts with each README literal replaced; each must occur (none go stale)."""
    texts = [block.text for block in chosen]
    for literal, value in replacements.items():
        if not any(literal in text for text in texts):
            raise AssertionError(f"no README block of this kind contains {literal!r} any more")
        texts = [text.replace(literal, value) for text in texts]
    return texts
