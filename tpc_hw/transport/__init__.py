"""Devices over zenoh: the ``tpc-hw serve`` daemon (:mod:`.server`), the ``remote`` proxy
backend (:mod:`.remote`), their binary codec (:mod:`.codec`), key expressions (:mod:`.keys`),
RPC (:mod:`.rpc`) and session configuration (:mod:`.zenoh_config`; loopback, no multicast)."""
