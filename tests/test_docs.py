"""Every Python block of the README and of docs/*.md runs as written, on its own, and the
docs' table of Config fields is the declaration's."""

import re
from pathlib import Path

import pytest

from prl_jax.config import field_table

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


def python_blocks(path: Path) -> list[str]:
    text = path.read_text()
    return [chunk.split("```", 1)[0] for chunk in text.split("```python\n")[1:]]


BLOCKS = [(p, i, code) for p in DOCS for i, code in enumerate(python_blocks(p))]


def test_every_doc_page_is_linked_from_the_readme_and_blocks_were_found():
    readme = (ROOT / "README.md").read_text()
    for page in DOCS[1:]:
        assert f"docs/{page.name}" in readme, page.name
    assert len(BLOCKS) >= 12


@pytest.mark.slow
@pytest.mark.parametrize("path,index,code", BLOCKS,
                         ids=[f"{p.name}-{i}" for p, i, _ in BLOCKS])
def test_block_runs_as_written(path, index, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a block that writes files writes them here
    exec(compile(code, f"{path.name}[block {index}]", "exec"), {"__name__": "__docs__"})


def test_the_field_table_is_the_declaration():
    assert field_table() in (ROOT / "docs" / "training.md").read_text()


@pytest.mark.parametrize("path", DOCS + [ROOT / "experiments" / "README.md", ROOT / "benchmarks" / "README.md"],
                         ids=lambda p: p.name if p.parent.name != "experiments" else "experiments-README")
def test_links_resolve_and_no_placeholder_is_left(path):
    text = path.read_text()
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (path.parent / target).exists(), f"{path.name}: broken link {target}"
    placeholders = re.findall(r"^[A-Z][A-Z_]{5,}$", text, flags=re.M)
    assert not placeholders, f"{path.name}: unfilled {placeholders}"
