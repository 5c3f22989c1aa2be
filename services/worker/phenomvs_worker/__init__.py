"""PhenoMVS workers (Celery): the app and one thin task per pipeline stage."""
