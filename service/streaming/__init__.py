"""The stream's logic without the socket: `session` answers one stream's frames,
`registry` counts the process's open streams. `service.api.stream` is the WebSocket
around them."""
