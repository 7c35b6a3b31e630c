"""
The results page, ``docs/RESULTS.md``: one table per claim. A benchmark script run with
``--results docs/RESULTS.md --claim NAME`` writes its table there itself, with the command, the
date and the commit it ran at, between markers that a later run of the same claim replaces; the
rest of the page is left as it is. The suite checks the page: every command on it parses with its
script's own arguments, and every commit it names exists.
"""

import argparse
import datetime
import re
import shlex
import subprocess
import sys
from pathlib import Path

from sb3_selfreflect.common.checkpoints import write_atomically

# A claim's block: "<!-- result: NAME -->" … "<!-- /result -->".
_BEGIN = "<!-- result: {claim} -->"
_END = "<!-- /result -->"
_HEADING = "# Results\n"
# A commit as the page names one: a date, then a short hash within the same line or table row.
# (at least one letter, so that a count such as 1000000 is not taken for one).
_DATED_COMMIT = re.compile(r"\b20\d\d-\d\d-\d\d\b.*?\b((?=[0-9]*[a-f])[0-9a-f]{7,40})\b")


def current_commit(root: str | Path = ".") -> str:
    """
    The short hash of ``HEAD`` in the repository holding ``root``, marked ``+ changes`` when tracked
    files differ from it (the number then belongs to no commit yet); ``unknown`` outside git.
    """
    try:
        commit, changes = (
            subprocess.run(["git", *command], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
            for command in (["rev-parse", "--short", "HEAD"], ["status", "--porcelain", "--untracked-files=no"])
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit} + changes" if changes else commit


def render(command: str, table: str, commit: str, date: datetime.date | None = None, notes: str = "") -> str:
    """
    A claim's block: the command in a bash fence, the date and commit, the table, then ``notes``.

    :param command: the command line that printed ``table``
    :param table: a markdown table
    :param commit: as :func:`current_commit` gives it
    :param date: today's by default
    :param notes: text after the table (what the script's other output said), optional
    """
    date = date or datetime.date.today()
    parts = [f"```bash\n{command}\n```", f"{date.isoformat()}, {commit} (written by the command).", table.strip()]
    if notes.strip():
        parts.append(notes.strip())
    return "\n\n".join(parts)


def write_result(path: str | Path, claim: str, block: str) -> Path:
    """
    Put ``block`` (from :func:`render`) in the results page under ``claim``: in place of that claim's
    earlier block, or as a new section at the end (the page is created if missing). Atomic.

    :param path: the results page
    :param claim: the claim's name, also the new section's heading
    :param block: the block's text
    :return: the path written
    """
    if not claim.strip() or "-->" in claim or "\n" in claim:
        raise ValueError(f"a claim's name is one line of text without '-->', got {claim!r}")
    path = Path(path)
    text = path.read_text() if path.exists() else _HEADING
    begin = _BEGIN.format(claim=claim)
    fenced = f"{begin}\n{block.strip()}\n{_END}"
    start = text.find(begin)
    if start < 0:
        text = text.rstrip("\n") + f"\n\n## {claim}\n\n{fenced}\n"
    else:
        end = text.find(_END, start)
        if end < 0:
            raise ValueError(f"{path}: the block of {claim!r} has no closing {_END}")
        text = text[:start] + fenced + text[end + len(_END) :]
    return write_atomically(path, text)


def script_commands(text: str) -> list[list[str]]:
    """
    The ``python scripts/….py`` commands in the page's bash fences, each split as a shell would
    (line continuations joined, a trailing ``# comment`` dropped).
    """
    commands = []
    for fence in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in fence.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if len(words) >= 2 and words[0] == "python" and words[1].startswith("scripts/"):
                commands.append(words[1:])
    return commands


def named_commits(text: str) -> list[str]:
    """The commits the page names beside a date (``2026-12-18, 17b15f7`` or a table row with both)."""
    return [match.group(1) for line in text.splitlines() for match in [_DATED_COMMIT.search(line)] if match]


def add_result_arguments(parser: argparse.ArgumentParser, claim: str) -> None:
    """``--results PAGE`` and ``--claim NAME``, for a script that can write its table (see :func:`publish`)."""
    parser.add_argument("--results", type=Path, help="also write the table into this results page (docs/RESULTS.md)")
    parser.add_argument("--claim", default=claim, help=f"the claim's name on the results page (default: {claim})")


def publish(args: argparse.Namespace, table: str, notes: str = "") -> None:
    """Write ``table`` into ``args.results`` under ``args.claim`` if ``--results`` was given, with this command."""
    if args.results is None:
        return
    command = shlex.join(["python", *sys.argv])
    block = render(command, table, current_commit(Path(sys.argv[0]).resolve().parent), notes=notes)
    print(f"wrote the claim {args.claim!r} into {write_result(args.results, args.claim, block)}")
