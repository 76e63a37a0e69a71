"""Cross-site and rebinding protection of the server: Host against the bound names, Origin on every state-changing
request, a Content-Security-Policy on the page that forbids inline script (issue 11 #2, #5)."""

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app


@pytest.fixture()
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        yield c


@pytest.mark.parametrize("host,status", [("127.0.0.1:8000", 200), ("localhost:8000", 200), ("[::1]:8000", 200),
                                         ("localhost", 200), ("evil.example", 400), ("evil.example:8000", 400),
                                         ("127.0.0.1.evil.example", 400)])
def test_host_header_is_one_of_the_bound_names(client, host, status):
    r = client.get("/api/health", headers={"Host": host})
    assert r.status_code == status, r.text
    if status == 400:
        assert r.json() == {"detail": f"Host {host!r} is not a name this server is bound to"}
        assert client.get("/", headers={"Host": host}).status_code == 400  # the page too (DNS rebinding)


def test_a_named_host_and_allowed_hosts(tmp_path):
    s = Settings(data_dir=tmp_path, headless=True, host="0.0.0.0", token="t", allowed_hosts=("cockpit.lan",))
    with TestClient(create_app(s)) as c:
        auth = {"X-Cockpit-Token": "t"}
        assert c.get("/api/health", headers={**auth, "Host": "cockpit.lan:8000"}).status_code == 200
        assert c.get("/api/health", headers={**auth, "Host": "evil.example"}).status_code == 400


@pytest.mark.parametrize("origin,status", [("http://evil.example", 403), ("null", 403),
                                           ("http://localhost:8000", 403), ("http://127.0.0.1:8000", 201)])
def test_origin_is_checked_on_state_changing_requests(client, origin, status):
    r = client.post("/api/datasets", files={"file": ("m.csv", b"pose,e1\n")}, data={"robot": "kr360-rail"},
                    headers={"Origin": origin})
    if status == 403:
        assert r.status_code == 403 and r.json() == {"detail": f"Origin {origin!r} may not change this server's state"}
        assert client.delete("/api/calibrations/x", headers={"Origin": origin}).status_code == 403
        assert client.get("/api/health", headers={"Origin": origin}).status_code == 200  # reads are not refused
    else:
        assert r.status_code == 422  # passed the check; the file itself is bad
        r = client.post("/api/posesets", json={"count": 0}, headers={"Origin": "http://localhost:8000",
                                                                      "Host": "localhost:8000"})
        assert r.status_code == 422
    assert client.post("/api/posesets", json={"count": 0}).status_code == 422  # no Origin (a script): checked as usual


def test_page_has_a_content_security_policy_without_inline_script(client):
    csp = client.get("/").headers["content-security-policy"]
    rules = dict(r.strip().split(" ", 1) for r in csp.split(";") if r.strip())
    assert rules["script-src"] == "'self'" and rules["object-src"] == "'none'" and "unsafe" not in rules["default-src"]
    assert rules["frame-ancestors"] == "'self'"
    assert client.get("/static/app.js").headers["content-security-policy"] == csp
    api = client.get("/api/health").headers
    assert api["x-content-type-options"] == "nosniff"
