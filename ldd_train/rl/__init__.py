"""Reinforcement learning with LDD (phase 2): the learners (``impala.py``, ``ppo.py``: one readable
loop each) and what they share: environment vectors, acting, held-out evaluation, policy export, and
``observations.py`` (live observations -> the tensors a teacher saw in pretraining).

The models are in ``ldd_train.models`` (``agent.py``: ``Agent``, ``FrozenTeacher``) and the losses in
``ldd_train.objectives`` (``vtrace``, ``gae``, ``policy``, ``distillation``). Nothing is imported here,
so ``import ldd_train.rl.observations`` stays light.
"""
