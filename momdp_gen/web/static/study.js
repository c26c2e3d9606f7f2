// Keyboard moves on the task page, and one submission per form (a double click or a
// held key does not send the same step twice; the server refuses a repeat anyway).
(function () {
  "use strict";
  document.querySelectorAll("form").forEach(function (form) {
    form.addEventListener("submit", function (ev) {
      if (form.dataset.sent) { ev.preventDefault(); return; }
      form.dataset.sent = "1";
      form.classList.add("sent");
    });
  });
  var moves = document.getElementById("moves");
  if (!moves) { return; }
  document.addEventListener("keydown", function (ev) {
    if (ev.altKey || ev.ctrlKey || ev.metaKey || ev.repeat) { return; }
    var id = ev.key === "ArrowLeft" ? "move-ccw" : ev.key === "ArrowRight" ? "move-cw" : null;
    if (id) { ev.preventDefault(); document.getElementById(id).click(); }
  });
})();
