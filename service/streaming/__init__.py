"""The stream's logic without the socket: `session` (StreamSession, a stream's whole life:
its start, its frames, its model switches, its end), `start` (the start message and its one
database session), `errors` (Close and the checks of every message), `services` (what a
stream uses of its process), `registry` (the process's open streams) and `wire` (the binary
frame). The sockets around it: `service.api.stream` on the API port, `service.dataplane`
on the data plane."""
