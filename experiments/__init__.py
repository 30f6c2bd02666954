"""tipcast's experiments: one folder per question, each with ``run.py`` and a README (question, command, result,
decision). ``python -m experiments`` lists them; ``python -m experiments NAME [ARGS]`` runs one. Experiments import
tipcast; tipcast never imports them."""
