"""The wire: the DBC (``protocol/softloop.dbc``), the codec, the serial framing, the python-can
buses (serial, slcan, SocketCAN, any python-can interface) and the enums read from the DBC's
value tables. Imports nothing of the host but :mod:`host.errors`."""
