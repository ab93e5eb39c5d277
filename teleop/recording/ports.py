"""The default ports of a served Rerun stream, without importing Rerun (for ``--help`` texts)."""

#: HTTP port of the web viewer a serving stream hosts.
DEFAULT_WEB_PORT = 9090
#: Port of the gRPC server a serving stream hosts (and of a spawned native viewer).
DEFAULT_GRPC_PORT = 9876
