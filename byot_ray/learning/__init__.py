"""Learning: the networks, the learners and what plays or stores a policy, in plain Python
and torch (no Ray, nothing of ``runtime`` or ``algorithms``; ``tests/test_layers.py`` checks it).

``models`` (the actor-critics), ``model_setup`` (a config's network: ``ModelShape``,
``make_model``), ``ppo`` (the fine-tuner), ``distill`` (the distiller's steps), ``multitask``
(multi-game PPO and PCGrad updates), ``evaluation`` (the greedy evaluation protocol),
``teachers`` (anything that gives logits and values, loaded from a source) and
``checkpoint`` (the checkpoint file format and ``RunState``)."""
