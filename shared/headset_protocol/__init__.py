"""The headset protocol v1 (docs/protocol.md) as both ends speak it: framing and frames, the coordinate
conventions, the token scheme, TLS for clients, and the read-only observer client. The gateway serves
it (services/tcp_gateway); the reference headset, the simulator's wearers and the web view speak it."""
