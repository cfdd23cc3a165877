"""What ``tactar serve`` prints: the URLs to open on the Quest, a QR code, both ways in."""

from __future__ import annotations

import io

from tactar.server._settings import ServeSettings
from tactar.server._tls import CertificatePaths, certificate_fingerprint, lan_addresses


def page_urls(settings: ServeSettings, token: str, *, port: int | None = None,
              tls: bool | None = None) -> dict[str, list[str]]:
    """``lan``: URLs for the headset over Wi-Fi; ``local``: for ``adb reverse``."""
    port = settings.port if port is None else port
    tls = settings.tls if tls is None else tls
    scheme = "https" if tls else "http"
    hosts = lan_addresses() if settings.host in ("0.0.0.0", "") else [settings.host]
    lan = [f"{scheme}://{h}:{port}/?token={token}" for h in hosts if h != "127.0.0.1"]
    local = [f"{scheme}://localhost:{port}/?token={token}"]
    return {"lan": lan, "local": local}


def qr_text(url: str) -> str:
    """The URL as a QR code drawn with block characters."""
    import segno

    out = io.StringIO()
    segno.make(url, error="l").terminal(out=out, compact=True, border=2)
    return out.getvalue()


def banner(settings: ServeSettings, token: str, cert: CertificatePaths | None, *,
           port: int | None = None, robot: str = "simulated arm", qr: bool = True) -> str:
    """The start-up text."""
    port = settings.port if port is None else port
    urls = page_urls(settings, token, port=port, tls=cert is not None)
    lines = [f"tactar serve: {robot}, listening on {settings.host}:{port}", ""]
    if cert is not None:
        lines += ["Quest 3 over Wi-Fi: open in the Quest browser"]
        lines += [f"  {u}" for u in urls["lan"]] or ["  (no LAN address found; use adb below)"]
        lines += [
            "",
            "  The certificate is self-signed: on the warning page tap 'Advanced', then",
            "  'Proceed to ... (unsafe)'. Do it once; it is kept in",
            f"  {cert.cert.parent} and reused.",
            f"  SHA-256 fingerprint: {certificate_fingerprint(cert.cert)}",
            "",
            "Quest 3 over USB (adb):",
            f"  adb reverse tcp:{port} tcp:{port}",
            f"  then open {urls['local'][0]}",
            "  (or start with --no-tls and open the http:// localhost URL: no certificate step)",
        ]
    else:
        lines += [
            "TLS is off (--no-tls): WebXR needs a secure context, which localhost is.",
            "Quest 3 over USB (adb):",
            f"  adb reverse tcp:{port} tcp:{port}",
            f"  then open {urls['local'][0]}",
            "",
            "Quest 3 over Wi-Fi needs HTTPS: start without --no-tls and open",
            *[f"  {u.replace('http://', 'https://')}" for u in urls["lan"]],
        ]
    lines += [
        "",
        "Without the token in the URL the page can only watch; one client controls at a time.",
        "Controls: hold grip = clutch (move), trigger = gripper, A = start/stop episode,",
        "B = discard episode, thumbstick press = reset tactile reference.",
    ]
    first = (urls["lan"] if cert is not None and urls["lan"] else urls["local"])[0]
    if qr:
        lines += ["", f"QR code for {first}:", qr_text(first)]
    return "\n".join(lines)
