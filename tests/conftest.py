"""Shared test setup. The markers (`slow`, `realtime`, `browser`) are registered in pyproject.toml;
`make test-fast` runs the suite without `slow`.

A `browser` test (the replay page in headless chromium, tests/test_replay.py) needs Debian's chromium
and chromedriver, which `make setup` cannot install (no root): without them the test is skipped with a
reason that names the packages, or fails where DUALCL_REQUIRE_BROWSER=1 (set by .ci/run, which installs
them). Checked before the test's fixtures are set up, so no fixture tries to start a missing browser."""
import importlib.util
import os
import shutil

import pytest

BROWSER_PACKAGES = ("needs the Debian packages chromium and chromium-driver "
                    "(apt-get install chromium chromium-driver); .ci/run installs them")


def _browser_missing() -> str | None:
    """Why a browser test cannot run here, or None when it can."""
    missing = [name for name in ("chromium", "chromedriver") if not shutil.which(name)]
    if missing:
        return f"browser test: {' and '.join(missing)} not found: {BROWSER_PACKAGES}"
    if importlib.util.find_spec("selenium") is None:
        return "browser test: needs selenium, the 'replay' extra (pip install 'dualcl[replay]'; make setup installs it)"
    return None


def pytest_runtest_setup(item):
    if item.get_closest_marker("browser") is None:
        return
    reason = _browser_missing()
    if reason is None:
        return
    if os.environ.get("DUALCL_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{reason} (DUALCL_REQUIRE_BROWSER=1: required here)", pytrace=False)
    pytest.skip(reason)
