"""Run the study with waitress (a production WSGI server, pure Python)."""
from __future__ import annotations

import faulthandler
import ipaddress
import logging
import secrets
import signal
import sys

from ..errors import MomdpError
from . import conditions
from .app import SESSIONS_PER_CLIENT, create_app
from .db import Store


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# waitress: a connection idle (no byte read or written) this long is closed, checked every
# CLEANUP seconds; beyond LIMIT open connections no new one is accepted. Slow clients
# (slowloris) can still fill it: a public study has a reverse proxy in front (README).
CHANNEL_TIMEOUT, CLEANUP, CONNECTION_LIMIT = 20, 5, 1000


def run(conditions_path, db_url: str, host: str = "127.0.0.1", port: int = 8000, admin_secret: str | None = None,
        threads: int = 8, secure_cookies: bool = False, echo=print, sessions_per_client: int | None = None,
        trusted_proxy: str | None = None, channel_timeout: int = CHANNEL_TIMEOUT,
        connection_limit: int = CONNECTION_LIMIT) -> None:
    study = conditions.load(conditions_path)
    if admin_secret is not None and len(admin_secret) < 12:
        raise MomdpError("--admin-secret: at least 12 characters")
    if admin_secret is None:
        admin_secret = secrets.token_urlsafe(18)
        echo(f"admin secret (for /admin and its exports, user any): {admin_secret}", err=True)
    store = Store(db_url)
    try:
        store.claim()
        app = create_app(study, store, admin_secret, secure_cookies,
                         sessions_per_client=SESSIONS_PER_CLIENT if sessions_per_client is None else sessions_per_client)
    except BaseException:
        store.close()
        raise
    from waitress import create_server
    # waitress warns at every queued task under load: one line per request, not news to an operator
    logging.getLogger("waitress.queue").setLevel(logging.ERROR)
    try:
        # behind --trusted-proxy, the client's address (the bound on new sessions) is its X-Forwarded-For
        proxy = ({"trusted_proxy": trusted_proxy, "trusted_proxy_count": 1,
                  "trusted_proxy_headers": {"x-forwarded-for", "x-forwarded-proto"}} if trusted_proxy else {})
        server = create_server(app, host=host, port=port, threads=threads, ident="momdp-web",
                               max_request_body_size=64 * 1024, max_request_header_size=16 * 1024,
                               channel_timeout=channel_timeout, cleanup_interval=min(CLEANUP, channel_timeout),
                               connection_limit=connection_limit, clear_untrusted_proxy_headers=True, **proxy)
    except OSError as err:
        store.close()
        raise MomdpError(f"--host {host} --port {port}: {err.strerror}") from None
    if not is_loopback(host):
        echo(f"warning: {host} is reachable from other machines; put an HTTPS proxy in front "
             "(and pass --secure-cookies)", err=True)
    names = ", ".join(c.name for c in study.conditions)
    echo(f"listening on http://{host}:{server.effective_port}/ ({names}; database {store.shown})")
    sys.stdout.flush()

    def stop(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        store.close()
