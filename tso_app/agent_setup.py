"""Choose the agent: a baseline by name, or a policy bundle (the default from the config)."""

from __future__ import annotations

from pathlib import Path

from tso_app.errors import BadInput


def make_agent(cfg, spec, policy: str | None, baseline: str | None, seed: int = 0, *, quiet: bool = False):
    """(agent, description). An explicit --policy that cannot be loaded is bad input; the
    config's default bundle missing falls back to the heuristic baseline with a notice."""
    from policies.agents import BASELINES

    baseline = baseline or cfg.policy.baseline or None
    if policy and baseline:
        raise BadInput("give either --policy or --baseline, not both", field="--policy/--baseline")
    if baseline:
        if baseline not in BASELINES:
            raise BadInput(f"unknown baseline {baseline!r}; choose one of {', '.join(BASELINES)}", field="--baseline")
        return BASELINES[baseline](spec, seed), f"baseline:{baseline}"
    # --policy is relative to where the person is; the config's dir to the config file.
    path = Path(policy) if policy else (cfg.resolve_path(cfg.policy.path) if cfg.policy.path else None)
    explicit = policy is not None
    if path is None or not (path / "manifest.json").exists():
        if explicit:
            raise BadInput("no policy bundle here (manifest.json missing)", file=path)
        notice = (f"no policy bundle at {path} yet (train one with tso-app train); "
                  "using the heuristic baseline")
        return BASELINES["heuristic"](spec, seed), f"baseline:heuristic ({notice})"
    from policies.bundle import BundleError, load_agent

    try:
        agent = load_agent(path, spec)
    except BundleError as e:
        raise BadInput(str(e), file=e.file or path, field=e.field) from None
    return agent, f"policy:{path.name} ({path})"
