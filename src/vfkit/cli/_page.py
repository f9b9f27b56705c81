"""The page's and OpenIGTLink's start-up checks and helpers, shared by ``vfkit station`` and
``vfkit study --live``: who may reach the page (its token, loopback, allowed host names) and
OpenIGTLink, the page's URL, and the page process started early."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from typing import Any


def _is_loopback(host: str) -> bool:
    """Whether ``host`` is localhost or a loopback address."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_igtl_exposure(a: argparse.Namespace) -> None:
    """OpenIGTLink beyond loopback is a decision: it needs the addresses it may serve."""
    if not _is_loopback(a.igtl_host) and not a.igtl_allow:
        raise ValueError(
            f"--igtl-host {a.igtl_host} opens OpenIGTLink, which has no authentication or "
            "encryption, beyond this machine: name who may connect with --igtl-allow "
            "ADDR[/PREFIX] ... (or keep 127.0.0.1 and use an SSH tunnel, docs/teleop.md)"
        )
    if a.igtl_allow:
        from vfkit.teleop.igtl import parse_allow

        parse_allow(a.igtl_allow)


def _page_access(a: argparse.Namespace) -> dict:
    """The page's token options from --no-token, --token-file and --allow-host."""
    token = None
    if a.token_file:
        if a.no_token:
            raise ValueError("--no-token and --token-file exclude each other")
        try:
            token = Path(a.token_file).read_text().strip()
        except OSError as e:
            raise ValueError(f"--token-file {a.token_file}: {e.strerror}") from None
        if len(token) < 22:
            raise ValueError(
                f"--token-file {a.token_file} holds {len(token)} characters; a token needs at "
                "least 22 (128 bits), e.g. python -c 'import secrets; "
                "print(secrets.token_urlsafe(24))'"
            )
    if a.no_token and not _is_loopback(a.host):
        raise ValueError(
            f"--no-token is accepted on loopback only, not with --host {a.host}: any machine "
            "that reaches the page could drive the robot"
        )
    return {"token": token, "no_token": a.no_token, "allow_hosts": tuple(a.allow_host or ())}


def _say_page(page: Any, a: argparse.Namespace, what: str) -> None:
    """The page's URL on stdout (the one place its token is shown), and the warning of a
    page without one."""
    print(f"{what}: {page.url}", flush=True)
    if page.token is None:
        print(
            "warning: the page has no token (--no-token): any program on this machine, any "
            "web page in its browsers included, can reach it; only the Origin check stands",
            file=sys.stderr,
            flush=True,
        )


def _early_page_process() -> Any:
    """The page process, started before the station's own imports so that it loads beside
    them and the station's build (:func:`vfkit.station.pageproc.prestart` adopts it), or
    None if it cannot be started (serve_page then starts one)."""
    import subprocess

    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vfkit.station.pageproc"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
    except OSError:
        return None
    try:
        from vfkit.station import pageproc
    except BaseException:
        proc.kill()
        raise
    pageproc.prestart(proc)
    return proc
