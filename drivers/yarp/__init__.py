"""A pure-Python YARP 3.x client (no YARP bindings): Bottle codec (:mod:`.bottle`), connection
handshake and message framing (:mod:`.wire`), name-server query (:mod:`.nameserver`), ports
(:mod:`.client`), and the iCub arm backend ``icub.yarp`` (:mod:`.controlboard`)."""
