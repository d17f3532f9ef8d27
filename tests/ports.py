"""Free 127.0.0.1 ports for a service under test (REST and Zenoh), so tests never meet a
service someone left running on the defaults."""

from cellctl.netutil import free_port


def service_env(api_port: int | None = None, zenoh_port: int | None = None) -> dict[str, str]:
    return {"CELLCTL__API__PORT": str(api_port or free_port()),
            "CELLCTL__ZENOH__LISTEN": f'["tcp/127.0.0.1:{zenoh_port or free_port()}"]'}
