"""Wire protocol version 1 (``docs/protocol.md``): layouts, the UDP and CAN codecs, the bus budget."""
