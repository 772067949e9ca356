"""Runs the examples of the documentation with an installed pyclog, in the current folder: every
```bash block that follows the line `<!-- example -->` in README.md and docs/*.md (its `.venv/bin/`
prefix dropped, so the installed `pyclog` runs), then every ```python block of docs/api.md in order,
in one namespace. Stops at the first failure.

    python .ci/docs-examples.py SOURCE_TREE     (the folder holding README.md and docs/)
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

MARK = "<!-- example -->"


def bash_examples(path: Path) -> list[str]:
    text = path.read_text()
    return [block for block in re.findall(re.escape(MARK) + r"\s*```bash\n(.*?)```", text, re.S)]


def main(src: Path) -> int:
    bin_dir = Path(sys.executable).parent
    for md in [src / "README.md", *sorted((src / "docs").rglob("*.md"))]:
        for block in bash_examples(md):
            for line in block.splitlines():
                command = line.split("  #", 1)[0].strip()
                if not command:
                    continue
                command = command.replace(".venv/bin/", f"{bin_dir}/")
                t0 = time.perf_counter()
                out = subprocess.run(command, shell=True, capture_output=True, text=True)
                print(f"docs-examples: {md.relative_to(src)}: {shlex.split(line)[0].rsplit('/', 1)[-1]} "
                      f"{' '.join(shlex.split(command)[1:3])} ... ({time.perf_counter() - t0:.0f} s, exit {out.returncode})",
                      file=sys.stderr)
                if out.returncode != 0:
                    print(out.stdout[-3000:], out.stderr[-3000:], file=sys.stderr)
                    return 1
    api = (src / "docs" / "api.md").read_text()
    namespace: dict = {}
    for k, code in enumerate(re.findall(r"```python\n(.*?)```", api, re.S)):
        t0 = time.perf_counter()
        exec(compile(code, f"docs/api.md block {k + 1}", "exec"), namespace)  # noqa: S102
        print(f"docs-examples: docs/api.md block {k + 1} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
