"""mkdocs hooks: the docs link to files of the repository outside docs/ (result figures and
summaries in results/, docker-compose.yml, deploy/nginx.conf). Each such link whose target exists
is published with the site under _repo/, so `mkdocs build --strict` still fails on every link
whose target does not exist."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files, InclusionLevel

OUTSIDE_LINK = re.compile(r"\]\((\.\./[^)\s#]+)")


def on_files(files: Files, config: Any) -> Files:
    docs = Path(config["docs_dir"])
    targets = {link for page in docs.rglob("*.md") for link in OUTSIDE_LINK.findall(page.read_text(encoding="utf-8"))}
    for link in sorted(targets):
        source = (docs / link).resolve()
        if source.is_file() and docs.parent in source.parents:
            relative = source.relative_to(docs.parent).as_posix()
            # a Markdown file becomes a page of the site, reached by its link only (not in the nav)
            inclusion = InclusionLevel.NOT_IN_NAV if source.suffix == ".md" else InclusionLevel.INCLUDED
            site, directory_urls = config["site_dir"], config["use_directory_urls"]
            dest = File(relative, str(docs.parent), site, directory_urls).dest_uri  # where mkdocs would put it
            files.append(File(link, str(docs), site, directory_urls, dest_uri=f"_repo/{dest}", inclusion=inclusion))
    return files
