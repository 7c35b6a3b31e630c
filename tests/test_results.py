"""The results page: scripts write their claims into it, and what it says can be run and traced."""

import argparse
import datetime
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_selfreflect.experiments.results import (
    current_commit,
    named_commits,
    publish,
    render,
    script_commands,
    write_result,
)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "RESULTS.md"


def script_parser(name: str) -> argparse.ArgumentParser:
    spec = importlib.util.spec_from_file_location(f"script_{Path(name).stem}", ROOT / name)
    assert spec is not None and spec.loader is not None, name
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if hasattr(module, "parser"):
        return module.parser()
    from sb3_selfreflect.experiments import paper  # reproduce_paper.py is paper.main

    assert module.main is paper.main, f"{name} has no parser()"
    return paper.parser()


def test_a_claim_replaces_its_own_block_and_leaves_the_page_around_it(tmp_path) -> None:
    page = tmp_path / "RESULTS.md"
    page.write_text("# Results\n\nIntro by hand.\n")
    day = datetime.date(2026, 12, 18)
    write_result(page, "Speed", render("python scripts/a.py", "| a |\n|---|\n| 1 |", "abc1234", day))
    write_result(page, "Quality", render("python scripts/b.py", "| b |\n|---|\n| 2 |", "def5678", day, "A note."))
    write_result(page, "Speed", render("python scripts/a.py --x", "| a |\n|---|\n| 3 |", "0a1b2c3", day))
    text = page.read_text()
    assert text.startswith("# Results\n\nIntro by hand.\n\n## Speed\n")
    assert text.count("<!-- result: Speed -->") == 1 and "| 1 |" not in text and "| 3 |" in text
    assert text.index("## Speed") < text.index("## Quality") and "| 2 |" in text and "A note." in text
    assert "2026-12-18, 0a1b2c3 (written by the command)." in text
    assert script_commands(text) == [["scripts/a.py", "--x"], ["scripts/b.py"]]
    assert named_commits(text) == ["0a1b2c3", "def5678"]


def test_a_broken_block_or_claim_name_is_refused(tmp_path) -> None:
    page = tmp_path / "RESULTS.md"
    page.write_text("# Results\n\n<!-- result: Speed -->\nhalf a block\n")
    with pytest.raises(ValueError, match="no closing"):
        write_result(page, "Speed", "new")
    assert page.read_text().endswith("half a block\n")  # nothing lost
    with pytest.raises(ValueError, match="one line"):
        write_result(page, "a --> b", "new")


def test_commands_are_joined_and_comments_dropped() -> None:
    text = "```bash\npython scripts/x.py --a 1 \\\n    --b 'two words'  # why\nmake demo  # python scripts/y.py\n```\n"
    assert script_commands(text) == [["scripts/x.py", "--a", "1", "--b", "two words"]]
    assert named_commits("| 2026-12-13 | aeb5ce3 | 1662 |\n2026-12-18, 1000000 steps\n") == ["aeb5ce3"]


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_publish_writes_the_command_and_the_commit_it_ran_at(tmp_path, monkeypatch) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    (repo / "bench.py").write_text("")
    subprocess.run([*git, "add", "bench.py"], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert current_commit(repo) == head
    monkeypatch.setattr(sys, "argv", [str(repo / "bench.py"), "--seeds", "2"])
    page = tmp_path / "RESULTS.md"
    publish(argparse.Namespace(results=page, claim="A claim"), "| x |\n|---|\n| 1 |")
    assert f"python {repo / 'bench.py'} --seeds 2\n" in page.read_text()
    assert f", {head} (written by the command)." in page.read_text()
    (repo / "bench.py").write_text("changed")
    assert current_commit(repo) == f"{head} + changes"
    assert current_commit(tmp_path) == "unknown"  # not a repository
    publish(argparse.Namespace(results=None, claim="Other"), "| y |")
    assert "Other" not in page.read_text()


def test_every_command_on_the_results_page_parses_with_its_script() -> None:
    commands = script_commands(RESULTS.read_text())
    assert len(commands) >= 5
    for script, *arguments in commands:
        try:
            script_parser(script).parse_args(arguments)
        except SystemExit:
            pytest.fail(f"docs/RESULTS.md: `python {script} {' '.join(arguments)}` does not parse (see stderr)")


@pytest.mark.skipif(not (ROOT / ".git").exists() or shutil.which("git") is None, reason="not a git checkout")
def test_every_commit_the_results_page_names_exists() -> None:
    commits = named_commits(RESULTS.read_text())
    assert len(commits) >= 5
    for commit in commits:
        found = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"], capture_output=True)
        assert found.returncode == 0, f"docs/RESULTS.md names {commit}, which is not a commit of this repository"
