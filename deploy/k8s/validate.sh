#!/usr/bin/env bash
# Validate the manifests in deploy/k8s offline, against the schemas of pinned Kubernetes
# versions, in strict mode (unknown fields are errors), with the kubernetes-validate package
# from PyPI (it ships the schemas; nothing is fetched at validation time).
#
# Usage: deploy/k8s/validate.sh
# Environment: K8S_VERSIONS, space-separated (default "1.30.0 1.37.0": the oldest version these
#              manifests target and the newest the pinned package has schemas for).
set -euo pipefail

k8s_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
cd "$k8s_dir"

kubernetes_validate_version=1.37.0
read -r -a k8s_versions <<<"${K8S_VERSIONS:-1.30.0 1.37.0}"

PIP_ROOT_USER_ACTION=ignore python3 -m pip install --quiet --disable-pip-version-check "kubernetes-validate==$kubernetes_validate_version"

# Every Kubernetes object here; kustomization.yaml is kustomize's own file, checked below.
manifests=()
for file in *.yaml; do
  [[ $file == kustomization.yaml ]] || manifests+=("$file")
done

for version in "${k8s_versions[@]}"; do
  python3 -m kubernetes_validate --strict --kubernetes-version "$version" "${manifests[@]}"
done

# kustomization.yaml lists only files that exist and were validated above.
python3 - "${manifests[@]}" <<'PY'
import sys
import yaml

validated = set(sys.argv[1:])
with open("kustomization.yaml") as f:
    resources = yaml.safe_load(f)["resources"]
missing = [r for r in resources if r not in validated]
if missing:
    sys.exit(f"kustomization.yaml: resources not among the validated manifests: {missing}")
print(f"kustomization.yaml: {len(resources)} resources, all validated")
PY
