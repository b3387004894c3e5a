"""The README's Layout section names every module of `planning/` and `mission/`, so a
newcomer finds each file there (a module added without a word in the README fails)."""

from __future__ import annotations

import re

import pytest

from .conftest import REPO


def _layout_section() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    match = re.search(r"^## Layout\n(.*?)(?=^## |\Z)", text, flags=re.S | re.M)
    assert match, "README.md has no '## Layout' section"
    return match.group(1)


@pytest.mark.parametrize("package", ["planning", "mission"])
def test_the_layout_names_every_module(package: str) -> None:
    layout = _layout_section()
    modules = sorted(
        p.relative_to(REPO / package).with_suffix("")
        for p in (REPO / package).rglob("*.py")
        if p.name not in ("__init__.py", "__main__.py")
    )
    assert len(modules) > 10
    missing = [str(m) for m in modules if f"`{m.name}`" not in layout]
    assert not missing, f"README.md's Layout section does not name {package}/ modules: {missing}"
