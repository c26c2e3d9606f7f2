"""What every command shares, below the model (pypa/build's _util and _ctx):

- `atomic`: whole-or-nothing writes (a temporary file beside the target, renamed when
  complete; several outputs all or none);
- `outputs`: the checks before any work (an output is never an input, a link, a device
  or a folder; its format from --format or the extension);
- `limits`: the caps on what a file may declare (states, bytes, memory), from
  MOMDP_MAX_STATES;
- `signals`: SIGTERM and SIGHUP as Ctrl-C, and the stop requests the solver polls;
- `progress`: progress on stderr, on a terminal only, never with --quiet;
- `plots`: matplotlib without a display, figures saved through `atomic`;
- `strictjson`: JSON that refuses repeated keys and NaN (the study's API, `serve`);
- `csvsafe`: CSV cells a spreadsheet could run, guarded on writing and undone on reading;
- `threads`: BLAS on one thread, set before numpy loads (simulation, a sweep's points).
"""
