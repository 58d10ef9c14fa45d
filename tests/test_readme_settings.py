"""The README's settings block lists every section and key, with its default."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from dsph_post.settings import Settings

ROOT = Path(__file__).resolve().parents[1]


def test_readme_settings_block_is_every_default():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "one settings block in the README"
    documented = tomllib.loads(blocks[0])
    assert documented == Settings().to_dict()
