"""The runnable examples of docs/api.md: its ```python blocks, each named by its first line
(``# example: NAME``), executed by the tests that hold their compiled programs (tests/test_api_doc.py
checks that every block is named and run)."""

import re
from pathlib import Path

API_DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"
RUNNERS = {"plan_step": "tests/test_api_doc.py", "sweep": "tests/test_sweep.py", "parquet": "tests/test_sweep.py",
           "tune": "tests/test_tune.py"}   # where each example runs (beside the compiled rollout it reuses)
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
_NAME = re.compile(r"# example: (\w+)\n")


def blocks(path: Path = API_DOC) -> dict[str, str]:
    """name -> code of every python block (ValueError for an unnamed or duplicate one)."""
    out = {}
    for m in _BLOCK.finditer(path.read_text()):
        code = m.group(1)
        name = _NAME.match(code)
        if name is None:
            raise ValueError(f"{path}: a python block without '# example: NAME' as its first line:\n{code[:200]}")
        if name.group(1) in out:
            raise ValueError(f"{path}: two blocks named {name.group(1)!r}")
        out[name.group(1)] = code
    return out


def run(names, cwd: Path, namespace: dict | None = None) -> dict:
    """Execute the named blocks in order, in ``cwd``, in one namespace (returned)."""
    import os
    ns = {"__name__": "__api_doc__"} if namespace is None else namespace
    code = blocks()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        for name in names:
            exec(compile(code[name], f"{API_DOC}:{name}", "exec"), ns)
    finally:
        os.chdir(old)
    return ns
