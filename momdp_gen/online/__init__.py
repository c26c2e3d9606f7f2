"""Running a policy against a human, step by step:

- `executor`: `Executor`, the robot's side: the belief update over adaptability and
  compliance at the observed x, the action from the policy (or its controller);
- `simulate`: one episode with a simulated human of a fixed type, its table of steps;
- `study`: a simulated population of humans, rates with intervals, the paper's figures;
- `serve`: `momdp-run serve`, the executor behind a strict JSON-lines protocol for a
  robot's own control software.
"""
