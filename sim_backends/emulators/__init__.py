"""Wire-level device emulators: each speaks a real device's protocol on a real transport
(python-can virtual bus, pty, pipe, loopback socket), so the real drivers are tested end to end
without hardware. Each is written from the protocol reference in ``shared/reference``, not from
the driver's codec; they share nothing but named constants.
"""
