"""The dive pipeline: the stages of a dive in order (stages.py), run with a cache, progress, a lock and the
manifest (run.py); `visnav process`, `visnav demo`, `visnav map` and `visnav sonar map` run it (docs/pipeline.md)."""
