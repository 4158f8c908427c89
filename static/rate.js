// The rater's landing page (server/ui/rating.py): rating link -> how it works -> hand-over to the
// 3D rating view. The rater token arrives in the URL fragment (#...), which browsers never send
// to a server; it is moved into this origin's localStorage and removed from the address bar.
// This page never learns which method made an arrangement: the rater API does not say.
"use strict";

(function () {
  const app = document.getElementById("app");
  if (!app) return;
  const storageKey = "tidysim-rater";

  const fromLink = decodeURIComponent(window.location.hash.replace(/^#(token=)?/, ""));
  if (fromLink) {
    window.localStorage.setItem(storageKey, fromLink);
    window.history.replaceState(null, "", window.location.pathname);
  }
  const token = () => window.localStorage.getItem(storageKey);

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) {
      if (key === "onclick") node.addEventListener("click", value);
      else node.setAttribute(key, value);
    }
    for (const child of children) node.append(child);
    return node;
  }
  function show(...children) {
    app.replaceChildren(el("section", { class: "card" }, ...children));
  }

  async function api(method, path) {
    for (let attempt = 0; ; attempt++) {
      let response = null;
      try {
        response = await fetch(path, { method, headers: { Authorization: "Bearer " + token() } });
      } catch (e) {
        response = null;
      }
      if (response && ![502, 503, 504].includes(response.status)) {
        let data = null;
        try { data = await response.json(); } catch (e) { data = null; }
        return { status: response.status, data };
      }
      if (!document.getElementById("reconnecting")) {
        app.prepend(el("p", { id: "reconnecting", class: "notice" },
          "The study server is not reachable right now — reconnecting…"));
      }
      await new Promise((resolve) => setTimeout(resolve, Math.min(500 * 2 ** attempt, 5000)));
    }
  }

  function invalid() {
    window.localStorage.removeItem(storageKey);
    show(el("h1", {}, "Rating link not valid"),
      el("p", {}, "This rating link is not valid. Please check that you copied the whole link, " +
        "or contact the researcher who sent it."));
  }

  function thankYou() {
    show(el("p", { class: "step" }, "Done"), el("h1", {}, "Thank you!"),
      el("p", {}, "All your ratings have been stored. You can close this tab now."));
  }

  async function start(event) {
    if (event) event.target.disabled = true;
    const answer = await api("POST", "/rate/handoff");
    if (answer.status !== 200) return invalid();
    // The frame page around the 3D rating view: this page turns into it where it can (static/simulator.js).
    const simulator = window.tidysimSimulator;
    if (!(simulator && simulator.open && simulator.open(answer.data.url))) window.location.assign(answer.data.url);
  }

  async function main() {
    if (!token()) {
      return show(el("h1", {}, "Please open your rating link"),
        el("p", {}, "This page is opened from the rating link you were given."));
    }
    const listing = await api("GET", "/api/rater/items");
    if (listing.status !== 200) return invalid();
    if (listing.data.state === "finished") return thankYou();
    const total = listing.data.items.length;
    const rated = listing.data.items.filter((i) => i.rating !== null).length;
    show(
      el("p", { class: "step" }, "Rating study"),
      el("h1", {}, rated ? "Welcome back" : "How it works"),
      el("p", {}, `You will see ${total} arrangements of objects, one after the other. For each, ` +
        "move the slider to say how tidy it is according to your own preferences, from 0 (not tidy " +
        "at all) to 10 (perfectly tidy)."),
      el("p", {}, "Your ratings are saved as you go. You can go back and change a rating until you " +
        "submit them at the end."),
      rated ? el("p", {}, `You have rated ${rated} of ${total} so far.`) : "",
      el("div", { class: "actions" },
        el("button", { id: "start", onclick: start }, rated ? "Continue rating" : "Start rating")),
    );
  }

  main();
})();
