"""mowerd-web: the operator's web app (Starlette + uvicorn), a process and unit of its own.

It talks to mowerd only through the control socket (mowerctl's client) and reads the
telemetry database read-only; docs/operator.md.
"""
