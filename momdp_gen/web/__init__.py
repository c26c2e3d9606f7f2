"""The online study (`momdp-run web`, README "The online study"): participants play
the rounds in a browser or through a JSON API, every step in a real database.
One module per concern, each importing only modules below it in this list:

- `server`: `momdp-run web`: the database claimed, the app under waitress until a signal;
- `loadtest`: simulated participants over loopback, for the bench and the tests;
- `app`: `create_app`, the Flask app assembled: its state, the security headers,
  the error replies, the three blueprints below;
- `pages`: the participant's pages (consent, instructions, rounds, questionnaire,
  completion code; cookies and forms) and the icon;
- `api`: the JSON API (`/api/v1`, bearer tokens, strict bodies) and `/healthz`;
- `admin`: the views behind the start-up secret: progress, comments, CSV downloads;
- `export`: `web-export` and `web-report`: learn's log, the participants table, the
  paper's measures and plots, each command's files all written or none;
- `context`: what a request reaches for: the state on `app.extensions["momdp"]`,
  the participant its token names, the form token, the error reply;
- `rounds`: the rules of a session (`Live`: the rounds in play, replayed from the
  database; a step, the goal, the answers, what a participant is shown; `Bad`);
- `robots`: the robots played with (a solved policy through the Executor, or
  `collect`'s probe), a round rebuilt from its recorded moves;
- `conditions`: the study file (conditions, rounds, questionnaire), validated;
- `db`: the database (SQLite or PostgreSQL), its schema, migrations and one-server lock;
- `templates/`, `static/`: the pages' HTML, the stylesheet, the script, the icon.
"""
