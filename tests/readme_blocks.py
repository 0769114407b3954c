"""Pull the marked ```python blocks out of README.md so tests run them as written."""

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_block(marker: str) -> str:
    """The README's ```python block whose first line is ``# README example: <marker>``."""
    text = README.read_text()
    for chunk in text.split("```python\n")[1:]:
        code = chunk.split("```", 1)[0]
        if code.startswith(f"# README example: {marker}\n"):
            return code
    raise LookupError(f"no README block marked {marker!r}")
