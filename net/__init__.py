"""The network edge: the room server, its bus (memory or NATS) and the call client (docs/protocol.md)."""
