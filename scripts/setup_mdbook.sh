#!/usr/bin/env bash
# mdBook, which builds the user guide (docs/), from crates.io with `cargo install`; only the HTML
# renderer and its search (no server or file watcher). Does nothing when this version is there.
set -euo pipefail
version=0.5.4
if [ "$(mdbook --version 2>/dev/null)" != "mdbook v$version" ]; then
    echo "setup: installing mdbook $version"
    cargo install mdbook --locked --version "$version" --no-default-features --features search --quiet
fi
