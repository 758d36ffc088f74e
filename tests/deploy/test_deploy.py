"""The deployment files (deploy/): linted and validated by the tools of their formats, and held
to the code they run: the commands and settings exist, the probes are the service's, the
scaler targets the workers and counts our store's queue, the grace periods cover the shutdown
the code implements.

What runs here: hadolint on the Dockerfile; kubernetes-validate --strict on every core object
(Deployment, Service, Job, Secret, PodDisruptionBudget: the API server's OpenAPI schemas of
Kubernetes 1.30 and the newest the package has); KEDA's ScaledObject and TriggerAuthentication,
which kubernetes-validate skips, against schemas transcribed from KEDA's CRDs with unknown
fields refused (tests/deploy/keda.py); `docker-compose config -q` on the compose file; the KEDA query on a real PostgreSQL store. The image itself is
built and run in test_image.py.
"""

from __future__ import annotations

import inspect
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import kubernetes_validate
import pytest
import yaml
from sqlalchemy import create_engine, text

from service.queue.procrastinate_queue import QUEUE_NAME, ProcrastinateQueue
from service.settings import Settings
from service.store import Store
from service.supervisor import Supervisor
from service.worker import DEFAULT_DRAIN_S
from tests.deploy import keda
from tests.deploy.tools import debian_tool, hadolint, need
from tests.postgres import fresh_database

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
DOCKERFILE = DEPLOY / "Dockerfile"
COMPOSE = DEPLOY / "compose.yaml"
KUBERNETES = DEPLOY / "kubernetes"

#: The Kubernetes versions the core objects are validated against: the oldest still in wide use
#: that has every API the manifests use, and the newest kubernetes-validate knows.
KUBERNETES_VERSIONS = ("1.30.0", kubernetes_validate.latest_version())

#: The commands the containers run (Dockerfile CMD, compose `command`, Kubernetes `args`),
#: each a `cellplace` subcommand and its flags.
CELLPLACE_COMMANDS = {
    ("serve",),
    ("serve", "--api-only"),
    ("worker",),
    ("migrate",),
}

#: What compose needs from the environment of `docker compose` itself (test values).
COMPOSE_ENV = {
    "POSTGRES_PASSWORD": "compose-test-password",
    "CELLPLACE_API_KEYS": "key-one,key-two",
    "CELLPLACE_SHARE_SECRET": "0123456789abcdef0123",
}

SETTING_NAMES = {f"CELLPLACE_{name.upper()}" for name in Settings.model_fields}


# ----------------------------------------------------------------------------------- loading


def kubernetes_objects() -> list[dict[str, Any]]:
    """Every object of the kustomization's resources, in order."""
    kustomization = yaml.safe_load((KUBERNETES / "kustomization.yaml").read_text())
    objects = []
    for name in kustomization["resources"]:
        for doc in yaml.safe_load_all((KUBERNETES / name).read_text()):
            if doc is not None:
                objects.append(doc)
    return objects


def find(kind: str, name: str) -> dict[str, Any]:
    matches = [
        o for o in kubernetes_objects() if o["kind"] == kind and o["metadata"]["name"] == name
    ]
    assert len(matches) == 1, f"{kind}/{name}: {len(matches)} objects"
    return matches[0]


def pod_specs() -> Iterator[tuple[str, dict[str, Any]]]:
    """(object, pod spec) of every Deployment and Job."""
    for o in kubernetes_objects():
        if o["kind"] in ("Deployment", "Job"):
            yield f"{o['kind']}/{o['metadata']['name']}", o["spec"]["template"]["spec"]


def containers() -> Iterator[tuple[str, dict[str, Any]]]:
    for where, spec in pod_specs():
        for c in spec["containers"]:
            yield f"{where}/{c['name']}", c


def compose_config() -> dict[str, Any]:
    """The compose file as docker-compose resolves it (interpolated, anchors merged)."""
    tool = need(debian_tool, "docker-compose")
    done = subprocess.run(
        [tool, "-f", str(COMPOSE), "config"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **COMPOSE_ENV},
    )
    assert done.returncode == 0, done.stderr
    return dict(yaml.safe_load(done.stdout))


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    joined = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


# ---------------------------------------------------------------------------------- Dockerfile


def test_hadolint_passes_on_the_dockerfile() -> None:
    done = subprocess.run(
        [need(hadolint), "--no-color", "--failure-threshold", "style", str(DOCKERFILE)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and not done.stdout.strip(), done.stdout + done.stderr


def test_every_rule_hadolint_is_told_to_ignore_is_explained() -> None:
    """An inline ``# hadolint ignore=DLxxxx`` only below a comment that names the rule and says
    why; no configuration file that ignores rules silently."""
    lines = DOCKERFILE.read_text().splitlines()
    ignores = [(i, line) for i, line in enumerate(lines) if "hadolint ignore=" in line]
    for i, line in ignores:
        comment = []
        for above in reversed(lines[:i]):
            if not above.startswith("#"):
                break
            comment.append(above)
        text_above = " ".join(comment)
        for rule in line.split("=", 1)[1].split(","):
            rule = rule.strip()
            assert re.search(rf"\b{rule}\b.{{40,}}", text_above), (
                f"line {i + 1}: {rule} is ignored without a comment saying why"
            )
    assert not list(REPO.glob(".hadolint.y*ml")) and not list(DEPLOY.glob(".hadolint.y*ml"))


def test_the_dockerignore_keeps_what_the_dockerfile_copies() -> None:
    kept = {
        line[1:].rstrip("/")
        for line in (DEPLOY / "Dockerfile.dockerignore").read_text().splitlines()
        if line.startswith("!")
    }
    for word, rest in dockerfile_instructions():
        if word != "COPY" or rest.startswith("--from"):
            continue
        *sources, _destination = rest.split()
        for source in sources:
            assert source.rstrip("/") in kept, f"COPY {source}: left out of the build context"
            assert (REPO / source).exists(), f"COPY {source}: no such path"


def test_the_image_runs_as_a_numeric_non_root_user_with_a_healthcheck_on_healthz() -> None:
    instructions = dockerfile_instructions()
    users = [rest for word, rest in instructions if word == "USER"]
    assert users == ["10001:10001"]
    healthchecks = [rest for word, rest in instructions if word == "HEALTHCHECK"]
    assert len(healthchecks) == 1 and "/healthz" in healthchecks[0]
    stages = [rest for word, rest in instructions if word == "FROM"]
    assert len(stages) >= 2, "a multi-stage build"
    assert ("ENTRYPOINT", '["tini", "--", "cellplace"]') in instructions
    copies = [rest for word, rest in instructions if word == "COPY"]
    assert any("requirements.lock" in c for c in copies), "the lock is in the build"


# -------------------------------------------------------------------------------- Kubernetes


def test_the_kustomization_lists_every_manifest() -> None:
    listed = set(yaml.safe_load((KUBERNETES / "kustomization.yaml").read_text())["resources"])
    present = {p.name for p in KUBERNETES.glob("*.yaml")} - {"kustomization.yaml"}
    assert listed == present


def core_objects() -> list[dict[str, Any]]:
    return [o for o in kubernetes_objects() if "." not in o["apiVersion"].split("/")[0]]


@pytest.mark.parametrize("version", KUBERNETES_VERSIONS)
def test_core_objects_validate_strictly(version: str) -> None:
    """Each core object against the API's own schema, unknown fields refused (--strict)."""
    kinds = set()
    for o in core_objects():
        kubernetes_validate.validate(o, version, strict=True)
        kinds.add(o["kind"])
    assert kinds == {"Deployment", "Service", "Job", "Secret", "PodDisruptionBudget"}


def test_kubernetes_validate_strict_cli_passes_and_skips_only_custom_resources() -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "kubernetes_validate",
            "--strict",
            *sorted(KUBERNETES.glob("*.yaml")),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    output = done.stdout + done.stderr
    passed = re.findall(r"passed for resource (\S+)", output)
    assert len(passed) == len(core_objects())
    skipped = re.findall(r"Couldn't find schema for kind (\w+) with api version (\S+)", output)
    assert sorted(skipped) == [
        ("Kustomization", "kustomize.config.k8s.io/v1beta1"),
        ("ScaledObject", "keda.sh/v1alpha1"),
        ("TriggerAuthentication", "keda.sh/v1alpha1"),
    ]


def test_keda_objects_match_the_schemas_of_kedas_crds() -> None:
    """ScaledObject and TriggerAuthentication against KEDA's CRD schemas (tests/deploy/keda.py),
    unknown fields refused, and the postgresql trigger's own parameters."""
    custom = [o for o in kubernetes_objects() if o["apiVersion"].startswith("keda.sh/")]
    assert sorted(o["kind"] for o in custom) == ["ScaledObject", "TriggerAuthentication"]
    for o in custom:
        jsonschema.validate(o, keda.SCHEMAS[o["kind"]])
    (trigger,) = find("ScaledObject", "cellplace-worker")["spec"]["triggers"]
    metadata = set(trigger["metadata"])
    assert keda.POSTGRESQL_METADATA["required"] <= metadata <= keda.POSTGRESQL_METADATA["known"]
    auth = find("TriggerAuthentication", trigger["authenticationRef"]["name"])
    parameters = {ref["parameter"] for ref in auth["spec"]["secretTargetRef"]}
    assert parameters <= keda.POSTGRESQL_AUTH_PARAMETERS


def test_the_keda_schemas_refuse_what_the_crds_would_not_take() -> None:
    """The check above can fail: a misspelt field, a number where the CRD wants a string."""
    scaled = find("ScaledObject", "cellplace-worker")
    misspelt = json.loads(json.dumps(scaled))
    misspelt["spec"]["minReplicasCount"] = misspelt["spec"].pop("minReplicaCount")
    unquoted = json.loads(json.dumps(scaled))
    unquoted["spec"]["triggers"][0]["metadata"]["targetQueryValue"] = 1
    for bad in (misspelt, unquoted):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, keda.SCHEMAS["ScaledObject"])


def test_probes_are_the_services_health_endpoints() -> None:
    api = find("Deployment", "cellplace-api")
    (container,) = api["spec"]["template"]["spec"]["containers"]
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert container["startupProbe"]["httpGet"]["path"] == "/healthz"
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    env = {e["name"]: e.get("value") for e in container["env"]}
    assert ports["http"] == int(env["CELLPLACE_PORT"])
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        assert container[probe]["httpGet"]["port"] == "http"
    service = find("Service", "cellplace-api")
    assert service["spec"]["ports"][0]["targetPort"] == "http"
    paths = json.loads((REPO / "openapi" / "openapi.json").read_text())["paths"]
    assert "/healthz" in paths and "/readyz" in paths


def labels_of(kind: str, name: str) -> dict[str, str]:
    return dict(find(kind, name)["spec"]["template"]["metadata"]["labels"])


def test_selectors_and_disruption_budgets_take_the_right_pods() -> None:
    api, worker = (
        labels_of("Deployment", "cellplace-api"),
        labels_of("Deployment", "cellplace-worker"),
    )
    assert api != worker
    for kind, name, pods in [
        ("Deployment", "cellplace-api", api),
        ("Deployment", "cellplace-worker", worker),
        ("PodDisruptionBudget", "cellplace-api", api),
        ("PodDisruptionBudget", "cellplace-worker", worker),
    ]:
        selector = find(kind, name)["spec"]["selector"]["matchLabels"]
        assert selector.items() <= pods.items(), f"{kind}/{name}"
    assert find("Service", "cellplace-api")["spec"]["selector"].items() <= api.items()


def test_the_scaler_and_the_replicas_are_the_workers() -> None:
    scaled = find("ScaledObject", "cellplace-worker")
    target = scaled["spec"]["scaleTargetRef"]
    assert (target["apiVersion"], target["kind"]) == ("apps/v1", "Deployment")
    worker = find(target["kind"], target["name"])
    (container,) = worker["spec"]["template"]["spec"]["containers"]
    assert container["args"] == ["worker"]
    # KEDA's HPA owns the count: a replicas field would be reset by every `kubectl apply`.
    assert "replicas" not in worker["spec"]
    (trigger,) = scaled["spec"]["triggers"]
    assert trigger["type"] == "postgresql"
    find("TriggerAuthentication", trigger["authenticationRef"]["name"])
    services = compose_config()["services"]
    assert services["worker"]["command"] == ["worker"]
    assert services["worker"]["deploy"]["replicas"] >= 1
    assert [n for n, s in services.items() if "replicas" in s.get("deploy", {})] == ["worker"]


def test_secrets_hold_what_the_pods_and_keda_read() -> None:
    secret = find("Secret", "cellplace")
    keys = set(secret["stringData"])
    read: dict[str, set[str]] = {}
    for where, c in containers():
        for e in c.get("env", []):
            ref = e.get("valueFrom", {}).get("secretKeyRef")
            if ref:
                assert ref["name"] == "cellplace" and ref["key"] in keys, f"{where}: {ref}"
                read.setdefault(where, set()).add(ref["key"])
    auth = find("TriggerAuthentication", "cellplace-postgresql")
    for ref in auth["spec"]["secretTargetRef"]:
        assert ref["name"] == "cellplace" and ref["key"] in keys
    api = read["Deployment/cellplace-api/api"]
    assert {"CELLPLACE_API_KEYS", "CELLPLACE_SHARE_SECRET", "CELLPLACE_DATABASE_URL"} <= api
    # Workers and the migration never see a request: no API keys, no share secret.
    assert read["Deployment/cellplace-worker/worker"] == {"CELLPLACE_DATABASE_URL"}
    assert read["Job/cellplace-migrate/migrate"] == {"CELLPLACE_DATABASE_URL"}


def test_every_pod_runs_as_the_images_user_without_privileges() -> None:
    for where, spec in pod_specs():
        context = spec["securityContext"]
        assert context["runAsNonRoot"] is True and context["runAsUser"] == 10001, where
        assert spec.get("automountServiceAccountToken") is False, where
    for where, c in containers():
        assert c["image"] == "cellplace", where  # kustomization.yaml's `images` sets the tag
        assert c["securityContext"]["allowPrivilegeEscalation"] is False, where
        assert c["securityContext"]["capabilities"]["drop"] == ["ALL"], where


# ----------------------------------------------------------------------------------- compose


def test_docker_compose_config_passes() -> None:
    tool = need(debian_tool, "docker-compose")
    done = subprocess.run(
        [tool, "-f", str(COMPOSE), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **COMPOSE_ENV},
    )
    assert done.returncode == 0, done.stderr


def test_compose_refuses_to_start_without_the_secrets() -> None:
    """No default for a password, the API keys or the share secret: unset, compose says which."""
    tool = need(debian_tool, "docker-compose")
    for missing in COMPOSE_ENV:
        env = {k: v for k, v in {**os.environ, **COMPOSE_ENV}.items() if k != missing}
        done = subprocess.run(
            [tool, "-f", str(COMPOSE), "config", "-q"],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
        )
        assert done.returncode != 0 and missing in done.stderr, missing


def test_compose_runs_migrate_before_api_and_workers() -> None:
    services = compose_config()["services"]
    assert services["migrate"]["command"] == ["migrate"]
    assert services["migrate"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    for name in ("api", "worker"):
        assert services[name]["depends_on"]["migrate"]["condition"] == (
            "service_completed_successfully"
        )
    assert services["api"]["command"] == ["serve", "--api-only"]


# ------------------------------------------------------------------------------ the code's side


def commands_used() -> set[tuple[str, ...]]:
    """Every command line the deployment files give the image's `cellplace` entry point."""
    used = set()
    for word, rest in dockerfile_instructions():
        if word == "CMD" and rest.startswith("["):
            used.add(tuple(json.loads(rest)))
    for service in compose_config()["services"].values():
        if service.get("image", "").startswith("cellplace:"):
            used.add(tuple(service["command"]))
    for _, c in containers():
        used.add(tuple(c["args"]))
    return used


def test_the_containers_run_only_the_known_commands() -> None:
    assert commands_used() == CELLPLACE_COMMANDS


def test_the_known_commands_exist_in_the_cli() -> None:
    """Against `cellplace --help` (the subcommands) and each subcommand's --help (its flags)."""
    help_text = subprocess.run(
        [sys.executable, "-m", "service.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    listed = re.search(r"\{([a-z,]+)\}", help_text)
    assert listed, help_text
    subcommands = set(listed.group(1).split(","))
    for command in CELLPLACE_COMMANDS:
        assert command[0] in subcommands, command
        flags = subprocess.run(
            [sys.executable, "-m", "service.cli", command[0], "--help"],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        ).stdout
        for flag in command[1:]:
            assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", flags), command


def environment_names() -> dict[str, set[str]]:
    """CELLPLACE_* names the deployment files set inside containers, by file."""
    names: dict[str, set[str]] = {}
    dockerfile = {
        m
        for word, rest in dockerfile_instructions()
        if word == "ENV"
        for m in re.findall(r"\b(CELLPLACE_\w+)=", rest)
    }
    names["Dockerfile"] = dockerfile
    compose = set()
    for service in compose_config()["services"].values():
        compose |= {k for k in service.get("environment", {}) if k.startswith("CELLPLACE_")}
    compose |= set(re.findall(r"\$\{(CELLPLACE_\w+)", COMPOSE.read_text()))
    names["compose.yaml"] = compose
    kube = {e["name"] for _, c in containers() for e in c.get("env", [])}
    kube |= {k for k in find("Secret", "cellplace")["stringData"] if k.startswith("CELLPLACE_")}
    names["kubernetes"] = {n for n in kube if n.startswith("CELLPLACE_")}
    return names


def test_every_cellplace_variable_is_a_setting() -> None:
    for where, names in environment_names().items():
        assert names, where
        assert names <= SETTING_NAMES, f"{where}: not settings: {sorted(names - SETTING_NAMES)}"
    for _, c in containers():
        assert all(e["name"].startswith("CELLPLACE_") for e in c.get("env", []))


def supervisor_kill_after_s() -> float:
    """How long `Supervisor.stop` waits for its children after SIGTERM before SIGKILL: drain_s
    plus the margin its source adds (read from the source, so a change there fails this test
    until the manifests follow)."""
    source = inspect.getsource(Supervisor.stop)
    margin = re.search(r"self\.drain_s \+ ([0-9.]+) if timeout_s is None", source)
    assert margin, "Supervisor.stop's wait changed: update the grace periods in deploy/"
    return DEFAULT_DRAIN_S + float(margin.group(1))


def test_grace_periods_cover_the_shutdown_the_code_implements() -> None:
    kill_after = supervisor_kill_after_s()
    assert kill_after == 15.0  # the figure the manifests' comments give
    # The worker: the supervisor's wait, plus a release written over a slow database.
    worker = find("Deployment", "cellplace-worker")["spec"]["template"]["spec"]
    database_timeout = Settings.model_fields["database_timeout_s"].default
    assert worker["terminationGracePeriodSeconds"] >= kill_after + database_timeout
    # The API: the preStop pause first, then the same supervisor.
    api = find("Deployment", "cellplace-api")["spec"]["template"]["spec"]
    (container,) = api["containers"]
    pause = float(container["lifecycle"]["preStop"]["exec"]["command"][1])
    assert api["terminationGracePeriodSeconds"] >= pause + kill_after
    services = compose_config()["services"]
    for name in ("api", "worker"):
        grace = services[name]["stop_grace_period"]
        assert grace.endswith("s") and float(grace[:-1]) >= kill_after + database_timeout, name


# --------------------------------------------------------------------- the KEDA query, for real


@pytest.fixture
def pg_database() -> Iterator[str]:
    """URL of a fresh PostgreSQL database (dropped after the test)."""
    with fresh_database("cellplace_deploy_") as url:
        yield url


def test_the_keda_query_counts_the_waiting_and_running_jobs_of_our_queue(pg_database: str) -> None:
    """The ScaledObject's query, run as KEDA runs it (a plain SQL connection), on a database
    migrated as `cellplace migrate` does, with queue jobs in the states the count must tell
    apart: waiting, running (fetched by a registered worker, as procrastinate's worker does),
    cancelled, and another queue's."""
    (trigger,) = find("ScaledObject", "cellplace-worker")["spec"]["triggers"]
    settings = Settings(database_url=pg_database, queue="procrastinate")
    store = Store(pg_database)
    queue = ProcrastinateQueue(settings)
    try:
        store.migrate()
        queue.migrate()
        ids = []
        for i in range(7):
            record, _ = store.create_job("tenant-a", {"n": i}, name=None, robot_id="ur5e")
            queue.enqueue(record.id)
            ids.append(record.id)
        store.request_cancel("tenant-a", ids[0])
        queue.abort(ids[0])  # waiting: cancelled in the queue at once
        sync = queue.app.connector
        worker = sync.execute_query_one(query="SELECT * FROM procrastinate_register_worker_v1()")
        for _ in range(2):
            sync.execute_query_one(
                query="SELECT id FROM procrastinate_fetch_job_v2(%(queues)s::varchar[], %(w)s)",
                queues=[QUEUE_NAME],
                w=worker["worker_id"],
            )
        queue.app.configure_task("other.task", queue="other").defer()
        states = sync.execute_query_all(
            query="SELECT queue_name, status::text AS status, count(*) AS n FROM procrastinate_jobs "
            "GROUP BY 1, 2 ORDER BY 1, 2"
        )
    finally:
        queue.close()
        store.close()
    assert [(s["queue_name"], s["status"], s["n"]) for s in states] == [
        ("cellplace", "cancelled", 1),
        ("cellplace", "doing", 2),
        ("cellplace", "todo", 4),
        ("other", "todo", 1),
    ]
    engine = create_engine(pg_database)
    try:
        with engine.connect() as connection:
            counted = connection.execute(text(trigger["metadata"]["query"])).scalar_one()
    finally:
        engine.dispose()
    assert counted == 6  # 4 waiting + 2 running; the cancelled one and the other queue's are not
    assert int(trigger["metadata"]["targetQueryValue"]) == 1  # one worker process per pod
