"""Remote inference: the policy on one machine (`deploy.py serve=host:port`), the arm on another
(`deploy.py policy_server=ws://host:port`). wire.py: the versioned message format; policy_fit.py: whether a
policy fits the robot side, compared before the arm moves; token.py: the shared secret; client.py:
`RemotePolicy`, which run_rollout drives as a local policy; server.py: `PolicyServer`, handed a policy that
eval/deploy.py loaded. docs/remote_inference.md tells the whole story."""
