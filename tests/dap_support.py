"""A real, local DAP2 (OPeNDAP) server: pydap's, over chosen netCDF files, on a loopback port."""

import socketserver
import threading
from contextlib import contextmanager
from pathlib import Path
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

import netCDF4
import numpy as np
import pytest


class _QuietWSGI(WSGIRequestHandler):
    def log_message(self, *args) -> None:
        pass


class _ThreadingWSGIServer(socketserver.ThreadingMixIn, WSGIServer):
    daemon_threads = True


def dap_site(root: Path, aliases: dict[str, str] | None = None):
    """pydap's DAP2 server for the files in root, at /thredds/dodsC/ and at /hyrax/.

    /hyrax/NAME (no DAP suffix) answers an HTML page, as some servers do, so only its .dds says
    that it is a DAP data set. aliases maps a data set path (as HYCOM's THREDDS names them, with
    no file suffix) to a file name in root.
    """
    from pydap.handlers.netcdf_handler import NetCDFHandler
    from pydap.wsgi.app import DapServer

    class InMemoryNetCDF(NetCDFHandler):
        """pydap's netCDF handler with each variable's stored values in memory.

        pydap 3.5's lazy reader reshapes every slice to the whole variable's shape, so it cannot
        answer a hyperslab (pydap issue #130); the same stored (packed) values from memory can.
        """

        def __init__(self, filepath) -> None:
            super().__init__(filepath)
            with netCDF4.Dataset(filepath) as nc:
                nc.set_auto_maskandscale(False)
                for name, var in self.dataset.items():
                    var.data = np.asarray(nc[name][:])

    dap = DapServer(str(root))
    dap.handlers = [InMemoryNetCDF]

    def site(environ, start_response):
        path = environ.get("PATH_INFO", "")
        for prefix in ("/thredds/dodsC", "/hyrax"):
            if path.startswith(prefix + "/"):
                rest = path.removeprefix(prefix)
                for alias, name in (aliases or {}).items():
                    if rest.startswith(f"/{alias}."):
                        rest = f"/{name}" + rest.removeprefix(f"/{alias}")
                if prefix == "/hyrax" and (root / rest.lstrip("/")).is_file():
                    start_response("200 OK", [("Content-Type", "text/html")])
                    return [b"<html><body>OPeNDAP data request form</body></html>"]
                return dap({**environ, "PATH_INFO": rest}, start_response)
        start_response("404 Not Found", [("Content-Type", "text/plain")])
        return [b"not found"]

    return site


@contextmanager
def serve_dap(root: Path, aliases: dict[str, str] | None = None):
    """The DAP2 server over root's files, on a free loopback port: its base URL."""
    pytest.importorskip(
        "pydap.wsgi.app", reason="pydap is not installed (pip install 'pydap[server,netcdf]')"
    )
    server = make_server(
        "127.0.0.1",
        0,
        dap_site(root, aliases),
        server_class=_ThreadingWSGIServer,
        handler_class=_QuietWSGI,
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_port}"
    finally:
        server.shutdown()
        thread.join(timeout=10)
