"""The repository as a new user meets it: a short README whose links resolve, no reference
to files outside the repository, and everything the README's steps write ignored by git."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The README is a guide; the reference lives in docs/.
README_MAX_LINES = 250


def _tracked_files() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    listed = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    return [ROOT / name for name in listed.split("\0") if name]


def test_the_readme_is_a_short_guide() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    headings = [line for line in lines if line.startswith("## ")]
    assert "## The two commands" in headings and "## Your first 15 minutes" in headings
    assert "## Where to go next" in headings


def test_every_relative_link_of_the_readme_resolves() -> None:
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    relative = [t.split("#")[0] for t in targets if not re.match(r"[a-z]+:", t)]
    assert relative, "the README links to the docs"
    missing = [t for t in relative if t and not (ROOT / t).exists()]
    assert missing == []


def test_nothing_refers_to_files_outside_the_repository() -> None:
    pattern = re.compile(r"\.\./shared|shared/design")
    offenders = []
    for path in _tracked_files():
        if path == Path(__file__).resolve() or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # binary files (pictures, artifacts)
            continue
        if pattern.search(text):
            offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []


@pytest.mark.parametrize(
    "written",
    [
        "reports/mpc-2days/report.html",  # pumpsched report --out reports/…
        "data/reports/0123/report.html",  # the service's reports
        "data/runs/bcq-pi1/policy.pt",  # pumpsched train --out data/runs/…
        "data/generated/worms/operation.parquet",  # pumpsched data generate
        "data/datasets/0123/operation.parquet",  # the service's data sets
        "data/uploads/0123.csv",
        "data/pumpsched.db",
        "data/key_secret",
        "build/site/index.html",  # make docs
    ],
)
def test_what_the_guide_and_the_service_write_is_ignored(written: str) -> None:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    status = subprocess.run(
        ["git", "check-ignore", "-q", "--no-index", written], cwd=ROOT, check=False
    ).returncode
    assert status == 0, f"{written} would show as untracked: add it to .gitignore"
