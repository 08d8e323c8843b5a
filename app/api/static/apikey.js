// The API key of the browser pages (the live map at / and the SPARQL page), kept in this browser
// tab only (sessionStorage): typed into the page's key input, or handed over in the link's
// fragment (#key=...), which browsers never send to a server; it is then taken out of the
// address bar and history. Requests carry it as "Authorization: Bearer", to this origin only.
// An ES module: map.js imports it, and so does the SPARQL page's script.
var STORED = "waitr-key";

// Fills input with the tab's key (from the link first) and keeps what is typed into it; calls
// onChange, if given, after each change is kept. Returns authorization(target): the headers to
// add to a request for target (a URL or a path): none without a key or for another origin.
export function apiKey(input, onChange) {
  var linked = new URLSearchParams(window.location.hash.slice(1)).get("key");
  if (linked) {
    sessionStorage.setItem(STORED, linked);
    history.replaceState(null, "", window.location.pathname + window.location.search);
  }
  input.value = sessionStorage.getItem(STORED) || "";
  input.addEventListener("change", function () {
    sessionStorage.setItem(STORED, input.value.trim());
    if (onChange) onChange();
  });
  return function authorization(target) {
    var key = input.value.trim();
    if (!key) return {};
    // Only to this page's own origin: never to an endpoint a tab (or a link) points elsewhere.
    var url = new URL(target, window.location.href);
    return url.origin === window.location.origin ? { Authorization: "Bearer " + key } : {};
  };
}
