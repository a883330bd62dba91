"""``pitfleet serve``: the real-time dispatch service a mine's fleet management system calls, the simulated FMS
that drives it (:mod:`pitfleet.serve.fms`), and the live map.

This package needs the ``serve`` extra (``pip install 'pitfleet[serve]'``: FastAPI, uvicorn, pydantic, httpx);
the rest of pitfleet never imports it. Import :func:`pitfleet.serve.app.create_app` to build the application.
"""
