// The study landing page: consent -> enrolment -> instructions -> hand-over to the 3D app.
// The participant token stays in this origin's localStorage, so the same study link resumes the
// same participant later (no second consent). Nothing is stored anywhere before consent. An id in
// the link is no credential: on another device a participant continues through a one-time resume
// link from the researcher (`?resume=<ticket>`), which also skips the consent already given. A
// researcher's test run (`?test_run=<ticket>`, the dashboard's Try the study) starts at the
// consent as a participant would, also in a study not open to participants; agreeing enrols it.
"use strict";

(function () {
  const config = JSON.parse(document.getElementById("study-config").textContent || "{}");
  const app = document.getElementById("app");
  if (!app || !config.study) return; // an error page: nothing to drive

  const params = new URLSearchParams(window.location.search);
  const externalId = params.get("PROLIFIC_PID") || params.get("external_id") || null;
  const prolificId = (name) => (/^[A-Za-z0-9_-]{1,100}$/.test(params.get(name) || "") ? params.get(name) : null);
  const resumeTicket = params.get("resume");
  const testTicket = config.test_run ? params.get("test_run") : null; // checked by the server
  const storageKey = "tidysim:" + config.study;

  const loadSaved = () => {
    try { return JSON.parse(window.localStorage.getItem(storageKey) || "null"); } catch (e) { return null; }
  };
  const save = (value) => window.localStorage.setItem(storageKey, JSON.stringify(value));
  const forget = () => window.localStorage.removeItem(storageKey);

  // --- rendering helpers (text only: study texts are never interpreted as HTML) ---
  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) {
      if (key === "onclick") node.addEventListener("click", value);
      else node.setAttribute(key, value);
    }
    for (const child of children) node.append(child);
    return node;
  }
  function paragraphs(text) {
    // Blank lines separate paragraphs; lines starting with "- " become a list.
    const box = document.createDocumentFragment();
    for (const block of String(text || "").split(/\n\s*\n/)) {
      const lines = block.split("\n").filter((l) => l.trim());
      if (!lines.length) continue;
      if (lines.every((l) => /^\s*[-*] /.test(l))) {
        box.append(el("ul", {}, ...lines.map((l) => el("li", {}, l.replace(/^\s*[-*] /, "")))));
      } else {
        box.append(el("p", {}, lines.join(" ")));
      }
    }
    return box;
  }
  function show(...children) {
    app.replaceChildren(el("section", { class: "card" }, ...children));
    const heading = app.querySelector("h1");
    if (heading) heading.focus?.();
  }
  function showProblem(title, message, retry) {
    show(el("h1", {}, title), el("p", { class: "notice" }, message),
      retry ? el("div", { class: "actions" }, el("button", { onclick: retry }, "Try again")) : "");
  }

  // --- API calls; 502/503/504 and network errors are retried with back-off ---
  async function api(method, path, token, body) {
    const headers = { "Content-Type": "application/json" };
    if (token) headers.Authorization = "Bearer " + token;
    for (let attempt = 0; ; attempt++) {
      let response;
      try {
        response = await fetch(path, { method, headers, body: body ? JSON.stringify(body) : undefined });
      } catch (e) {
        response = null;
      }
      if (response && ![502, 503, 504].includes(response.status)) {
        let data = null;
        try { data = await response.json(); } catch (e) { data = null; }
        return { status: response.status, data };
      }
      showReconnecting();
      await new Promise((resolve) => setTimeout(resolve, Math.min(500 * 2 ** attempt, 5000)));
    }
  }
  function showReconnecting() {
    if (document.getElementById("reconnecting")) return;
    app.prepend(el("p", { id: "reconnecting", class: "notice" },
      "The study server is not reachable right now — reconnecting…"));
  }

  // --- steps ---
  function showConsent() {
    show(
      el("p", { class: "step" }, "Step 1 of 3 · Consent"),
      el("h1", { tabindex: "-1" }, config.title),
      el("div", { class: "consent-text" }, paragraphs(config.consent_text ||
        "You are invited to take part in a study about how people like to arrange objects. " +
        "Your arrangements are stored without your name.")),
      el("p", {}, "Do you agree to take part?"),
      el("div", { class: "actions" },
        el("button", { id: "agree", onclick: agree }, "I agree"),
        el("button", { id: "decline", class: "secondary", onclick: decline }, "I do not agree")),
    );
  }

  function decline() {
    forget();
    show(
      el("h1", { tabindex: "-1" }, "Thank you"),
      el("p", {}, "You chose not to take part. Nothing about you has been stored."),
      el("p", { class: "muted" }, "You can close this tab now."),
    );
  }

  async function agree(event) {
    event.target.disabled = true;
    // A token this browser already holds (e.g. another tab enrolled meanwhile) re-enrols its id.
    const held = loadSaved();
    const answer = await api("POST", `/api/studies/${encodeURIComponent(config.study)}/enrol`, null, {
      external_id: externalId, consent: true, resume_token: held ? held.token : null,
      consent_version: config.consent_version, test_run_ticket: testTicket,
      prolific_study_id: prolificId("STUDY_ID"), prolific_session_id: prolificId("SESSION_ID"),
    });
    if (answer.status === 200 || answer.status === 201) {
      save({ token: answer.data.token, participant_id: answer.data.participant_id, external_id: externalId });
      if (testTicket) { // used up: a reload resumes the test run
        params.delete("test_run");
        const rest = params.toString();
        window.history.replaceState(null, "", window.location.pathname + (rest ? "?" + rest : ""));
      }
      showInstructions();
    } else if (answer.status === 409 && answer.data && answer.data.detail === config.consent_changed) {
      // the researcher changed the consent while this page was open: the new text, read afresh
      show(el("h1", {}, "The consent has changed"), el("p", { class: "notice" }, describe(answer)),
        el("div", { class: "actions" }, el("button", { onclick: () => window.location.reload() }, "Read it again")));
    } else if (answer.status === 409) {
      showProblem("You have already started this study", describe(answer));
    } else if (answer.status === 429) {
      showProblem("Please wait a moment", "Many people are joining right now. Please try again in a minute.", showConsent);
    } else {
      showProblem("We could not start the study", describe(answer), showConsent);
    }
  }

  function showInstructions() {
    const scenes = config.scenes === 1 ? "one scene as you would like it to be"
      : `${config.scenes} scenes, one after the other, as you would like them to be`;
    show(
      el("p", { class: "step" }, "Step 2 of 3 · Instructions"),
      el("h1", { tabindex: "-1" }, "How it works"),
      paragraphs(config.instructions),
      el("p", {}, `You will arrange ${scenes}. ` +
        "It takes about five minutes. Everything you do is saved automatically."),
      el("ul", { class: "howto" },
        el("li", {}, el("b", {}, "1 · Place"), "Click an object in the list to put it on the table."),
        el("li", {}, el("b", {}, "2 · Move"), "Drag an object (or its arrows) to move it."),
        el("li", {}, el("b", {}, "3 · Turn"), "Drag the ring around the selected object to turn it."),
        el("li", {}, el("b", {}, "4 · Look"), "Drag the background to look around; scroll to zoom."),
      ),
      el("div", { class: "actions" }, el("button", { id: "start", onclick: start }, "Start")),
    );
    const saved = loadSaved();
    if (saved) askForLinkEarly(saved.token); // while this is read
  }

  // The one-time link to the 3D app is asked for while the instructions are read, so "Start"
  // opens it at once; one older than LINK_FRESH_MS (a ticket lives 10 minutes,
  // server/handoffs.py) or not given is asked for again when "Start" is pressed.
  const LINK_FRESH_MS = 5 * 60 * 1000;
  const handoffPath = `/study/${encodeURIComponent(config.study)}/handoff`;
  let early = null; // { token, at, link: Promise<string | null> }

  function askForLinkEarly(token) {
    const link = fetch(handoffPath, { method: "POST", headers: { Authorization: "Bearer " + token } })
      .then((response) => (response.status === 200 ? response.json() : null))
      .then((data) => (data && typeof data.url === "string" ? data.url : null), () => null);
    early = { token, at: Date.now(), link };
  }

  function earlyLink(token) {
    const asked = early;
    early = null;
    if (!asked || asked.token !== token || Date.now() - asked.at > LINK_FRESH_MS) return null;
    return asked.link;
  }

  async function start(event) {
    if (event) event.target.disabled = true;
    const saved = loadSaved();
    if (!saved) return showConsent();
    save({ ...saved, started: true });
    const link = await earlyLink(saved.token);
    if (link) return openScenes(link);
    const answer = await api("POST", handoffPath, saved.token);
    if (answer.status === 200) {
      openScenes(answer.data.url);
    } else if (answer.status === 401) {
      forget();
      showConsent();
    } else {
      showProblem("We could not open the study", describe(answer), start);
    }
  }

  // The frame page around the 3D app: this page turns into it where it can (static/simulator.js).
  function openScenes(url) {
    const simulator = window.tidysimSimulator;
    if (!(simulator && simulator.open && simulator.open(url))) window.location.assign(url);
  }

  async function showFinished(token) {
    show(el("h1", { tabindex: "-1" }, "Checking that everything is stored…"));
    const answer = await api("POST", "/api/participant/finish", token);
    if (answer.status !== 200) return resume();
    const { completion_code: code, redirect_url: redirect } = answer.data;
    show(
      el("p", { class: "step" }, "Step 3 of 3 · Done"),
      el("h1", { tabindex: "-1" }, "Thank you!"),
      el("p", {}, "All your arrangements have been stored."),
      code ? el("p", {}, "Your completion code:") : "",
      code ? el("p", {}, el("span", { class: "code", id: "completion-code" }, code)) : "",
      redirect ? el("div", { class: "actions" },
        el("button", { onclick: () => window.location.assign(redirect) }, "Continue")) : "",
    );
  }

  // The API's sentences start lower-case (they follow "error: " in logs); a page shows sentences.
  function sentence(text) {
    const trimmed = String(text).trim();
    if (!trimmed) return trimmed;
    const capital = trimmed[0].toUpperCase() + trimmed.slice(1);
    return /[.!?]$/.test(capital) ? capital : capital + ".";
  }

  function describe(answer) {
    const detail = answer.data && answer.data.detail;
    if (typeof detail === "string") return sentence(detail);
    return "Something went wrong (" + answer.status + "). Please try again.";
  }

  // A researcher-issued resume link: this browser takes over the participant's session (they
  // consented when they enrolled). The ticket is used up, so it leaves the address bar at once.
  async function redeemResumeLink() {
    params.delete("resume");
    const rest = params.toString();
    window.history.replaceState(null, "", window.location.pathname + (rest ? "?" + rest : ""));
    const answer = await api("POST", "/api/handoff/redeem", null, { kind: "resume", ticket: resumeTicket });
    if (answer.status === 200 && answer.data.study === config.study) {
      save({ token: answer.data.token, participant_id: null, external_id: null });
      return resume();
    }
    if (loadSaved()) return resume(); // e.g. the link opened twice in this browser
    showProblem("This resume link cannot be used",
      "It has expired or was used already. Please ask the researcher for a new one.");
  }

  // Returning visitor: resume without a second consent.
  async function resume() {
    const saved = loadSaved();
    if (!saved || (externalId && saved.external_id && saved.external_id !== externalId)) {
      if (saved) forget(); // a different participant on this browser
      // An id enrolled from another browser: said before asking for a consent it cannot use.
      if (config.already_enrolled) return showProblem("You have already started this study", config.already_enrolled);
      return showConsent();
    }
    const me = await api("GET", "/api/participant/me", saved.token);
    if (me.status === 401 || me.status === 404) {
      forget();
      return showConsent();
    }
    if (me.status !== 200) return showProblem("We could not open the study", describe(me), resume);
    if (!saved.participant_id) save({ ...saved, participant_id: me.data.participant_id });
    if (me.data.state === "finished") return showFinished(saved.token);
    const untouched = me.data.scenes.every((s) => s.state === "todo");
    if (untouched && !saved.started) return showInstructions();
    return start();
  }

  // A study that needs a computer (the researcher's setting `ask_for_computer`): on a phone or
  // tablet this is all the page shows, before anything else: no consent, no enrolment, and a
  // resume link stays unused for the computer. A computer is a device whose main pointer is fine
  // (a mouse or trackpad); a touch screen without one, or a small touch screen, is not.
  function onPhoneOrTablet() {
    const coarse = window.matchMedia("(pointer: coarse)").matches;
    const anyFine = window.matchMedia("(any-pointer: fine)").matches;
    const small = Math.min(window.screen.width, window.screen.height) < 600;
    return coarse && (!anyFine || small);
  }

  function showNeedsComputer() {
    const link = window.location.href;
    const copied = el("span", { class: "muted", role: "status" });
    const copy = navigator.clipboard ? el("button", { id: "copy-link", class: "secondary", onclick: async () => {
      try { await navigator.clipboard.writeText(link); copied.textContent = "Link copied."; }
      catch (e) { copied.textContent = "Copying did not work: please copy the link above by hand."; }
    } }, "Copy link") : "";
    show(
      el("h1", { tabindex: "-1", id: "needs-computer" }, "Please use a computer for this study"),
      el("p", {}, "This study needs a desktop or laptop computer with a mouse (or a trackpad). " +
        "You will move objects around a 3D scene, which does not work well on a phone or tablet."),
      el("p", {}, "To take part, open this same link on your computer:"),
      el("p", {}, el("span", { class: "link", id: "study-link" }, link)),
      el("div", { class: "actions" }, copy, copied),
      el("p", { class: "muted" }, "Nothing about you has been stored. You can close this page now."),
    );
  }

  // A study closed to participants shows "Study closed" (the page as served, for a newcomer); a
  // researcher's test run this browser holds goes on where it was, and a participant who took
  // part before it closed is told that their work is kept (not that nothing was stored).
  async function closedStudy() {
    const saved = loadSaved();
    if (!saved) return;
    const me = await api("GET", "/api/participant/me", saved.token);
    if (me.status !== 200 || me.data.study !== config.study) return;
    if (me.data.test_run) { resume(); return; }
    show(
      el("h1", { tabindex: "-1" }, "Study closed"),
      el("p", {}, "This study has closed, so no more changes can be made. What you saved before it " +
        "closed has been kept. Thank you for taking part."),
    );
  }

  if (config.ask_for_computer && onPhoneOrTablet()) showNeedsComputer();
  else if (testTicket) showConsent(); // a new test run, whatever this browser ran before
  else if (config.closed) closedStudy();
  else if (resumeTicket) redeemResumeLink(); else resume();
})();
