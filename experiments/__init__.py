"""tipcast's experiments: one folder per question, each with a README (question, command, result, decision)
and, where its code still runs, ``run.py``. ``python -m experiments`` lists them; ``python -m experiments NAME
[ARGS]`` runs one. Experiments import tipcast; tipcast never imports them."""
