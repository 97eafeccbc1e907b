"""A Meshcat port another process holds is ONE line naming the port, before any work (no scene
built, no replay written); a free --port, or none, serves. Servers listen on 127.0.0.1 only."""

from __future__ import annotations

import socket

import pytest

from focus_drake.cli import main


@pytest.fixture
def held_port():
    """A port held by a listening socket on 127.0.0.1 (as another Meshcat would hold it)."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen()
    yield server.getsockname()[1]
    server.close()


def _in_use(verb, port):
    return (f"focus-drake {verb}: --port {port}: in use (another Meshcat or server?); choose another "
            f"or omit --port\n")


def test_view_refuses_a_port_in_use_in_one_line(held_port, tmp_path, capsys):
    html = tmp_path / "scene.html"
    assert main(["view", "--scenario", "source_rope", "--port", str(held_port), "--duration", "0.1"]) == 2
    captured = capsys.readouterr()
    assert captured.err == _in_use("view", held_port) and "Meshcat:" not in captured.out
    assert main(["view", "--scenario", "source_rope", "--port", str(held_port), "--record", str(html)]) == 2
    assert capsys.readouterr().err == _in_use("view", held_port)
    assert not html.exists()


def test_start_meshcat_names_a_port_taken_after_the_checks(held_port):
    from focus_drake.errors import InputError
    from focus_drake.viz import start_meshcat

    with pytest.raises(InputError) as info:
        start_meshcat(held_port)
    assert f"{info.value}\n" == _in_use("view", held_port).removeprefix("focus-drake view: ")


def test_a_free_port_passes_the_check():
    from focus_drake.checks.inputs import check_port_free

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    check_port_free("--port", port)  # free: no error
    check_port_free("--port", None)
