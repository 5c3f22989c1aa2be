"""PhenoMVS HTTP API (FastAPI): routes, schemas and dependencies; every computation is a call into phenomvs."""
