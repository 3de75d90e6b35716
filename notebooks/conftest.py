"""Print one line per notebook as it starts, so a long `make test` shows where it is."""

_terminal = None


def pytest_configure(config):
    global _terminal
    _terminal = config.pluginmanager.get_plugin("terminalreporter")


def pytest_runtest_logstart(nodeid, location):
    path = nodeid.split("::", 1)[0]
    if path.endswith(".ipynb") and _terminal is not None:
        _terminal.write_line(f"executing {path}")
