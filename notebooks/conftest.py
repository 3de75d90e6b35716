"""Print one line per notebook as it starts, so a long `make test` shows where it is."""

_terminal = None


def pytest_sessionstart(session):
    # Looked up here, not in pytest_configure: this conftest can be configured before the terminal plugin.
    global _terminal
    _terminal = session.config.pluginmanager.get_plugin("terminalreporter")


def pytest_runtest_logstart(nodeid, location):
    path = nodeid.split("::", 1)[0]
    if path.endswith(".ipynb") and _terminal is not None:
        _terminal.write_line(f"executing {path}")
