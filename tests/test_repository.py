"""Promises about the repository itself: tests fail where the product is broken, the README is
for users and stays inside the repository."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_no_test_skips_on_a_missing_import():
    """Hard dependencies and dashkb's own modules are imported, never importorskip-ped: a
    broken install must fail. (Skips stay for data, Java and the optional server.)"""
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "tests").rglob("*.py")
                 if p.name != "test_repository.py" and "importorskip(" in p.read_text()]
    assert offenders == []



def test_readme_is_short_and_links_only_inside_the_repository():
    text = (ROOT / "README.md").read_text()
    assert len(text) < 15_000, f"README.md has {len(text)} characters"
    for target in re.findall(r"\]\(([^)]+)\)", text):
        assert not re.match(r"[a-z]+://|\.\./|/", target), f"README links outside the repository: {target}"
        assert (ROOT / target.split("#")[0]).exists(), f"README links to a missing file: {target}"
    assert "../shared" not in text
