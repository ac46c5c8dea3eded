"""The suite's own checks.

No process the launcher starts may need its SIGKILL: every process bounds its own shutdown below the
launcher's stop timeout (protocol.runtime.shutdown), so a kill is a bug, whichever test it came in. Each
:class:`ofnav.launch.Launcher` made during the session is followed; a test after which one of them
killed a process fails (in its teardown), and so does the session, for kills in a module's teardown
(where the end-to-end systems stop). A test that kills on purpose hands its launcher to
``kills_expected``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from ofnav import launch

_LAUNCHERS = pytest.StashKey[list[launch.Launcher]]()
_REPORTED = pytest.StashKey[set[int]]()  # id() of the kills already held against a test


def _kills(config: pytest.Config) -> list[launch.StopRecord]:
    return [k for launcher in config.stash.get(_LAUNCHERS, []) for k in launcher.killed]


def _describe(kills: list[launch.StopRecord]) -> str:
    return "; ".join(f"{k.name} (pid {k.pid}) killed after {k.waited_s:.1f} s without ending" for k in kills)


@pytest.fixture(scope="session", autouse=True)
def _follow_launchers(pytestconfig: pytest.Config) -> Iterator[None]:
    launchers: list[launch.Launcher] = []
    pytestconfig.stash[_LAUNCHERS] = launchers
    original = launch.Launcher.__init__

    def init(self: launch.Launcher, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        launchers.append(self)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(launch.Launcher, "__init__", init)
        yield


@pytest.fixture(autouse=True)
def _no_process_killed(pytestconfig: pytest.Config) -> Iterator[None]:
    before = {id(k) for k in _kills(pytestconfig)}
    yield
    now = _kills(pytestconfig)
    reported = pytestconfig.stash.setdefault(_REPORTED, set())
    reported.update(id(k) for k in now)
    kills = [k for k in now if id(k) not in before]
    if kills:
        pytest.fail(f"the launcher had to kill: {_describe(kills)}", pytrace=False)


@pytest.fixture
def kills_expected(pytestconfig: pytest.Config) -> Callable[[launch.Launcher], None]:
    """Call with a launcher whose kills the test makes on purpose: they are not held against it."""

    def expect(launcher: launch.Launcher) -> None:
        pytestconfig.stash[_LAUNCHERS].remove(launcher)

    return expect


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    config = session.config
    reported = config.stash.get(_REPORTED, set())
    kills = [k for k in _kills(config) if id(k) not in reported]
    if kills:
        reporter = config.pluginmanager.get_plugin("terminalreporter")
        message = f"the launcher had to kill (after the tests, in a teardown): {_describe(kills)}"
        if reporter is not None:
            reporter.write_line(message, red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
