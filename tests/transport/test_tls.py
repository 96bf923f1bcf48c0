"""The production profile for real: mutual TLS with generated certificates on loopback.

A CA, a daemon certificate (robot-pc), the control host's (control-pc) and another lab host's
(other-pc) are generated with ``cryptography``; the daemon listens on ``tls/127.0.0.1:PORT`` with
:func:`production_config` and its ACL naming ``control-pc``. The control host's proxy reads a
sample and its command is accepted; the other host reads too, but may neither put a command nor
call a state-changing RPC (the ACL drops them before the daemon sees them); a host without a
certificate of the lab's CA gets nothing.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import time
from pathlib import Path

import numpy as np
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from tests.transport.servers import free_endpoint, sim_arm
from tests.waits import until
from tpc_hw.errors import DeviceTimeoutError
from tpc_hw.samples import Stamp, Status
from tpc_hw.transport import codec, keys
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import production_config

pytestmark = pytest.mark.integration
RIG = "tls"


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(folder: Path, stem: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate
           ) -> tuple[str, str]:
    kp, cp = folder / f"{stem}.key", folder / f"{stem}.pem"
    kp.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                     serialization.PrivateFormat.PKCS8,
                                     serialization.NoEncryption()))
    cp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return str(cp), str(kp)


def _pki(folder: Path, ca_cn: str, hosts: list[str]) -> dict[str, tuple[str, str]]:
    """A CA and one certificate per host (CN = host, SAN localhost and 127.0.0.1)."""
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name(ca_cn)).issuer_name(_name(ca_cn))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - dt.timedelta(minutes=5))
          .not_valid_after(now + dt.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    out = {"ca": (_write(folder, ca_cn, ca_key, ca)[0], "")}
    for host in hosts:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(host)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5))
                .not_valid_after(now + dt.timedelta(days=1))
                .add_extension(x509.SubjectAlternativeName([
                    x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                    critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .sign(ca_key, hashes.SHA256()))
        out[host] = _write(folder, host, key, cert)
    return out


def _proxy(ep: str, ca: str, cert: tuple[str, str]) -> RemoteDevice:
    cfg = RemoteConfig(protocol="arm", device="right_arm", rig=RIG, connect=(ep,),
                       open_timeout_s=10.0, rpc_timeout_s=2.0, root_ca_certificate=ca,
                       certificate=cert[0], private_key=cert[1])
    return RemoteDevice(cfg)


def test_tls_profile_serves_reads_to_the_lab_and_commands_only_to_the_control_host(
        tmp_path: Path) -> None:
    pki = _pki(tmp_path, "lab-ca", ["robot-pc", "control-pc", "other-pc"])
    ca = pki["ca"][0]
    ep = free_endpoint("tls")
    arm = sim_arm()
    conf = production_config(listen=[ep], root_ca_certificate=ca,
                             certificate=pki["robot-pc"][0], private_key=pki["robot-pc"][1],
                             control_host_cert_name="control-pc")
    server = DeviceServer(arm, rig=RIG, session_conf=conf, watchdog_s=5.0).start()
    control = _proxy(ep, ca, pki["control-pc"])
    other = _proxy(ep, ca, pki["other-pc"])
    pub = None
    try:
        control.open()
        assert until(lambda: control.read().stamp.status is Status.OK)  # a sample over TLS
        control.activate()
        v = np.zeros(7)
        v[3] = 0.1
        control.send_velocity(v)
        assert until(lambda: server.commands >= 1)  # a command accepted over TLS
        other.open()  # status and limits: read-only RPCs pass the ACL
        assert until(lambda: other.read().stamp.status is Status.OK)
        with pytest.raises(DeviceTimeoutError):  # activate is the control host's only:
            other.remote_call("deactivate")  # the ACL drops the query, nobody answers
        pub = other._session.declare_publisher(keys.cmd_key(RIG, "right_arm"))
        rejected, before = server.rejected.total, server.commands
        for _ in range(20):
            pub.put(codec.encode(codec.ArmCommand(Stamp(1, 0), "velocity", 2 * v)),
                    attachment=control.client_id.encode())
        control.send_velocity(v)  # a marker after the forged ones
        assert until(lambda: server.commands >= before + 1)
        time.sleep(0.3)
        assert server.commands == before + 1
        assert server.rejected.total == rejected  # dropped by zenoh, never seen by the daemon
        other.stop()  # but anyone may stop the arm
        assert until(lambda: float(np.max(np.abs(arm.commanded_velocity))) == 0.0)
        assert server.device.state.value == "active"
    finally:
        if pub is not None:
            pub.undeclare()
        other.close()
        control.close()
        server.stop()


def test_a_host_without_a_lab_certificate_gets_nothing(tmp_path: Path) -> None:
    (tmp_path / "lab").mkdir()
    (tmp_path / "rogue").mkdir()
    lab = _pki(tmp_path / "lab", "lab-ca", ["robot-pc"])
    rogue = _pki(tmp_path / "rogue", "rogue-ca", ["control-pc"])
    ep = free_endpoint("tls")
    arm = sim_arm()
    conf = production_config(listen=[ep], root_ca_certificate=lab["ca"][0],
                             certificate=lab["robot-pc"][0], private_key=lab["robot-pc"][1],
                             control_host_cert_name="control-pc")
    server = DeviceServer(arm, rig=RIG, session_conf=conf, watchdog_s=5.0).start()
    try:
        # a certificate with the control host's name, but from another CA: no link at all
        cfg = RemoteConfig(protocol="arm", device="right_arm", rig=RIG, connect=(ep,),
                           open_timeout_s=1.5, root_ca_certificate=rogue["ca"][0],
                           certificate=rogue["control-pc"][0],
                           private_key=rogue["control-pc"][1])
        with pytest.raises(DeviceTimeoutError, match="no daemon"):
            RemoteDevice(cfg).open()
        assert server.published > 0 and server.commands == 0
    finally:
        server.stop()
