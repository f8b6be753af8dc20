#!/usr/bin/env bash
# Refuse a build context that holds credentials (docs/security.md): run by the Dockerfile's "check"
# stage on the context as Docker copied it (what .dockerignore let through), and by the tests.
#
#   docker/check-context.sh DIR     exit 0: no credential file in DIR; exit 1 and one line on stderr naming them
#
# Credential files: private keys (*.key, *.pem, *.p12, id_rsa*, id_ed25519*), Zenoh's credentials.txt, a
# Zenoh config holding a password (*.json5 with "password"), and the marker `quadcascade secrets init`
# writes into every secrets folder (a .gitignore starting with "# quadcascade secrets").
set -euo pipefail

dir="${1:?usage: check-context.sh DIR}"
found=()
while IFS= read -r -d '' f; do
    case "$(basename "$f")" in
        *.json5) grep -q '"password"' "$f" || continue ;;
        .gitignore) head -n 1 "$f" | grep -q '^# quadcascade secrets' || continue ;;
    esac
    found+=("${f#"$dir"/}")
done < <(find "$dir" -type f \( -name '*.key' -o -name '*.pem' -o -name '*.p12' -o -name 'id_rsa*' \
    -o -name 'id_ed25519*' -o -name credentials.txt -o -name '*.json5' -o -name .gitignore \) -print0 | sort -z)
if ((${#found[@]})); then
    echo "error: the build context holds credential files (${found[*]}): keep secrets outside the source tree" \
        "(quadcascade secrets init writes ~/.config/quadcascade/secrets by default; docs/security.md)" >&2
    exit 1
fi
