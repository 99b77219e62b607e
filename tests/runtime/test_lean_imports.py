"""samalm's processes import structlog and httpx without the extras they never use (rich,
click: ``samalm.lean_imports``), and those stay importable for whoever wants them."""

from __future__ import annotations

import json
import subprocess
import sys


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=False)


def test_logging_and_llm_client_leave_rich_and_click_unimported():
    proc = _run(
        "import sys, json\n"
        "from samalm.logs import configure_logging, get_logger\n"
        "import samalm.llm.client, samalm.llm.embedded\n"
        "configure_logging(level='info', json=True)\n"
        "get_logger('t').info('hello', n=1)\n"
        "before = {m: m in sys.modules for m in ('rich', 'click', 'pygments')}\n"
        "import rich.console, click\n"  # still installed, still importable
        "import httpx\n"
        "print(json.dumps({'before': before, 'rich': rich.console.__name__,\n"
        "                  'httpx_client': hasattr(httpx, 'AsyncClient')}))\n")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"before": {"rich": False, "click": False, "pygments": False},
                   "rich": "rich.console", "httpx_client": True}
    line = json.loads(proc.stderr.strip().splitlines()[-1])
    assert line["event"] == "hello" and line["n"] == 1 and line["level"] == "info"


def test_an_already_imported_extra_is_left_alone():
    """A process that imported rich before samalm (eval's progress bars could) keeps it,
    and structlog then uses it as it would without samalm."""
    proc = _run("import rich, sys\n"
                "import samalm.logs, structlog.dev\n"
                "print(structlog.dev.rich is sys.modules['rich'])\n")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True"


def test_the_robot_role_imports_without_the_extras():
    proc = _run("import sys\n"
                "import samalm.runtime.robot_role, samalm.runtime.sim_role, samalm.llm.fake\n"
                "import samalm.runtime.router_role\n"
                "print(sorted(m for m in ('rich', 'click', 'pygments') if m in sys.modules))\n")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
