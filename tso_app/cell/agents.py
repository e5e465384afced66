"""Choose the agent: a baseline by name, or a policy bundle (the default from the config)."""

from __future__ import annotations

from pathlib import Path

from tso_app.errors import BadInput


def make_agent(cfg, spec, policy: str | None, baseline: str | None, seed: int = 0, protocol: str = "tso"):
    """(agent, description). A baseline only when one is asked for (--baseline, or
    [policy] baseline); otherwise the bundle (--policy, or [policy] dir): a bundle that is
    missing or cannot be loaded is bad input (exit 2), never a silent fallback. The random
    baseline plays by ``protocol``'s rules (policies.outcome.PROTOCOLS). A bundle's agent runs
    with [policy] agent_options over its manifest's options (the description names them);
    a baseline has none."""
    from policies.agents import BASELINES, RANDOM_AGENTS
    from policies.outcome import PROTOCOLS

    baseline = baseline or cfg.policy.baseline or None
    if policy and baseline:
        raise BadInput("give either --policy or --baseline, not both", field="--policy/--baseline")
    if baseline:
        if baseline not in BASELINES:
            raise BadInput(f"unknown baseline {baseline!r}; choose one of {', '.join(BASELINES)}", field="--baseline")
        if baseline == "random" and PROTOCOLS[protocol].random_agent != "valid":
            return RANDOM_AGENTS[PROTOCOLS[protocol].random_agent](spec, seed), f"baseline:random ({protocol} rules)"
        return BASELINES[baseline](spec, seed), f"baseline:{baseline}"
    # --policy is relative to where the person is; the config's dir to the config file.
    if policy:
        path, where = Path(policy), "--policy"
    elif cfg.policy.path is not None:
        path, where = cfg.resolve_path(cfg.policy.path), "[policy] dir"
    else:
        raise BadInput("no policy: [policy] dir is empty and no --policy or --baseline was given",
                       file=cfg.origin("policy", "dir"), field="[policy] dir")
    if not (path / "manifest.json").is_file():
        hint = "train one with tso-app train all, or pass --baseline heuristic"
        raise BadInput(f"no policy bundle here (manifest.json missing); {hint}", file=path, field=where)
    from policies.bundle import BundleError, load_agent

    overrides = cfg.policy.agent_options.overrides()
    try:
        agent = load_agent(path, spec, overrides, overrides_from="[policy] agent_options")
    except BundleError as e:
        raise BadInput(e.problem, file=e.file or (cfg.origin("policy", "agent_options") if e.field == "[policy] agent_options" else path),
                       field=e.field) from None
    options = "".join(f", {k}={v}" for k, v in overrides.items())
    return agent, f"policy:{path.name} ({path}{options})"


def agent_options_set(cfg, baseline: str | None) -> dict:
    """The agent options [policy] agent_options sets over the bundle's (none for a baseline):
    what a row or record names beside its policy."""
    if baseline or cfg.policy.baseline:
        return {}
    return cfg.policy.agent_options.overrides()
