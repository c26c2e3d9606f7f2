"""What a solved policy does before a human meets it, as functions over one graph:

- `graph`: the walk from the initial belief (a node per (x, belief), every observation
  edge kept) and which nodes are terminal;
- `export`: the graph as our JSON, Graphviz DOT (with the task's words) and GraphML;
- `audit`: action use, terminal reachability, outcomes per human type, the value of
  the policy as a finite-state controller (`vector_fsc`), a comparison of two policies;
- `view`: the graph in a person's words, its layered layout and its static picture;
- `report`: the audit as one self-contained web page (`templates/report.html`).
"""
