"""docker/k8s.yaml against the Kubernetes API's own schemas, offline (kubernetes-validate ships
them), strictly: an unknown or misspelt field fails, as ``kubectl apply --validate=strict`` would.
Plus what the schemas cannot see: the names that tie the objects and the service together.
"""
from __future__ import annotations

from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from service.settings import Settings

K8S = Path(__file__).resolve().parents[2] / "docker" / "k8s.yaml"
#: read by the image's CMD, not by Settings
IMAGE_ENV = {"VOXCAST_WORKERS"}


def _docs() -> list[dict]:
    return [d for d in yaml.safe_load_all(K8S.read_text()) if d]


@pytest.mark.parametrize("version", [kubernetes_validate.latest_version(), "1.30"])
def test_every_object_is_valid_for_the_kubernetes_api_strictly(version):
    docs = _docs()
    assert sorted(d["kind"] for d in docs) == ["Deployment", "Service"]
    for d in docs:
        kubernetes_validate.validate(d, version, strict=True)  # raises ValidationError


def test_the_service_selects_the_pods_and_the_probes_name_the_port_and_env_names_a_setting():
    docs = {d["kind"]: d for d in _docs()}
    dep, svc = docs["Deployment"], docs["Service"]
    labels = dep["spec"]["template"]["metadata"]["labels"]
    assert dep["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert svc["spec"]["selector"].items() <= labels.items()
    (container,) = dep["spec"]["template"]["spec"]["containers"]
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"http": 8000}  # the image's PORT default
    assert {p["targetPort"] for p in svc["spec"]["ports"]} <= set(ports)
    for probe in ("readinessProbe", "livenessProbe"):
        assert container[probe]["httpGet"] == {"path": "/health", "port": "http"}
    settings = {"VOXCAST_" + name.upper() for name in Settings.model_fields} | IMAGE_ENV
    env = {e["name"] for e in container["env"]}
    assert env <= settings, env - settings
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    assert mounts == {"data": "/data"}  # the image's VOXCAST_DATA and VOLUME
    assert {v["name"] for v in dep["spec"]["template"]["spec"]["volumes"]} == set(mounts)
