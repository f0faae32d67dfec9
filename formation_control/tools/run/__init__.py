"""``formation-control run``.

Options (:mod:`.options`), processes (:mod:`.supervisor`), the run itself
(:mod:`.orchestrator`).
"""
