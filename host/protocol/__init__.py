"""The wire: the DBC (``protocol/softloop.dbc``), the codec, the serial framing, the python-can
buses (serial, slcan, SocketCAN, any python-can interface), CAN traces of every frame
(:mod:`host.protocol.trace`) and the enums read from the DBC's value tables
(:mod:`host.protocol.enums`). Imports nothing of the host but :mod:`host.errors`."""
