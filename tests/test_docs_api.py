"""Every Python block of docs/api.md runs as written, in order, as one script from the repository root."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_code_block_of_the_api_page_runs():
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)
    assert len(blocks) >= 4
    namespace: dict = {}
    old = os.getcwd()
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(io.StringIO()) as out:
            for k, block in enumerate(blocks):
                exec(compile(block, f"docs/api.md block {k + 1}", "exec"), namespace)
    finally:
        os.chdir(old)
    printed = out.getvalue()
    assert "cut success" in printed and "precision" in printed
    assert namespace["results"]["format"] == "vinebench.trial/1"
    assert namespace["doc"]["format"] == "vinebench.pruning/1"


def test_the_api_is_what_the_commands_write(tmp_path):
    """vinebench.prune gives pruning.json's cuts and scores as `vinebench prune` writes them."""
    import json

    import vinebench
    from vinebench.cli import main

    vine_file = ROOT / "assets" / "vines" / "trial_small.json"
    assert main(["prune", "--vine", str(vine_file), "--out", str(tmp_path / "p")]) == 0
    written = json.loads((tmp_path / "p" / "pruning.json").read_text())
    doc = vinebench.prune(vinebench.load_vine(vine_file), seed=0).document
    assert json.loads(json.dumps(doc["cuts"])) == written["cuts"]
    assert json.loads(json.dumps(doc["metrics"])) == written["metrics"]
    assert written["source"]["vine"] == str(vine_file) and doc["source"]["vine"] is None
