// The frame around the 3D app (server/api/pages.py frame_page): a branded loading screen from
// "Start" until the 3D view says it is interactive, with the viser app in an iframe underneath,
// so none of viser's own screens (connection panel, settings, warnings) is ever shown. The
// one-time link to the 3D app arrives in the URL fragment (never sent to a server) and leaves the
// address bar at once; a reload asks for a fresh link with the token this origin keeps.
// A landing page that holds the frame page's body (pages.py frame_template) becomes the frame
// page on "Start" (`window.tidysimSimulator.open`), without loading it.
"use strict";

(function () {
  // Loaded by every study page (static/study.html) and again by the frame page's own tag: one run.
  if (window.tidysimSimulator) return;
  window.tidysimSimulator = {};
  const config = JSON.parse(document.getElementById("study-config").textContent || "{}");

  // A browser without a usable GPU draws WebGL on the CPU (SwiftShader, llvmpipe, WARP): there each
  // frame costs in proportion to the canvas's pixels, hundreds of milliseconds at full size, so
  // the 3D app gets this many canvas pixels per CSS pixel instead (viser's `fixedDpr`).
  const SOFTWARE_PIXEL_RATIO = 0.5;

  // Software renderers by the names WebGL gives them (Chromium's SwiftShader, Mesa's llvmpipe and
  // softpipe, Windows' WARP "Microsoft Basic Render Driver").
  const SOFTWARE_RENDERER = /swiftshader|llvmpipe|softpipe|software|basic render/i;

  // The answer is kept for this tab (sessionStorage, this origin): the landing page asks while
  // its texts are read, so the frame page opens the 3D app without asking again (creating a
  // WebGL context costs 40-120 ms under software rendering, before the 3D app's page is asked for).
  const SOFTWARE_KEY = "tidysim:software-webgl";

  function probeSoftwareWebGL() {
    // failIfMajorPerformanceCaveat: the browser refuses such a context where it would render in
    // software (or not at all); a browser started to allow software WebGL (Chromium's
    // --enable-unsafe-swiftshader) hands one out, and names its renderer.
    const canvas = document.createElement("canvas");
    const options = { failIfMajorPerformanceCaveat: true };
    const gl = canvas.getContext("webgl2", options) || canvas.getContext("webgl", options);
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const renderer = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
    const lose = gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
    return SOFTWARE_RENDERER.test(renderer);
  }

  function softwareWebGL() {
    let known = null;
    try { known = window.sessionStorage.getItem(SOFTWARE_KEY); } catch (e) { known = null; }
    if (known === "1" || known === "0") return known === "1";
    const software = probeSoftwareWebGL();
    try { window.sessionStorage.setItem(SOFTWARE_KEY, software ? "1" : "0"); } catch (e) { /* private mode */ }
    return software;
  }

  let loading = null;

  if (!config.frame) {
    if (!document.getElementById("app")) return; // a message page: no 3D app follows
    // A landing page: find out now, once it is idle, what the frame page will need.
    const ask = () => { softwareWebGL(); };
    const idle = () => (window.requestIdleCallback ? window.requestIdleCallback(ask, { timeout: 2000 }) : setTimeout(ask, 200));
    if (document.readyState === "complete") idle();
    else window.addEventListener("load", idle, { once: true });
    // "Start": `frameUrl` is the frame page's address with the 3D app's one-time link in its
    // fragment (the hand-off's answer). With the frame page's body at hand this page becomes it:
    // the 3D app's page is asked for at once instead of after a second page (its HTML, style
    // sheet and scripts: 0.1-0.3 s). False: the caller goes to `frameUrl` instead.
    window.tidysimSimulator.open = function (frameUrl) {
      const template = document.getElementById("frame-page");
      const target = new URL(frameUrl, window.location.href);
      const link = decodeURIComponent(target.hash.slice(1));
      if (!template || target.origin !== window.location.origin || !link.startsWith("http")) return false;
      // The frame page's address, as a reload of it finds (it then asks for a fresh link); back
      // returns to the study link, loaded again as it would be after the frame page.
      window.history.pushState(null, "", target.pathname);
      window.addEventListener("popstate", () => window.location.reload());
      document.title = template.dataset.title || document.title;
      document.body.replaceChildren(template.content.cloneNode(true));
      becomeFrame();
      open(link);
      return true;
    };
    return;
  }
  becomeFrame();
  const fromFragment = decodeURIComponent(window.location.hash.slice(1));
  window.history.replaceState(null, "", window.location.pathname);

  function becomeFrame() {
    loading = document.getElementById("loading");
    document.body.classList.add("frame");
  }

  function storedToken() {
    const raw = window.localStorage.getItem(config.token_key);
    if (!raw || !config.token_field) return raw;
    try { return (JSON.parse(raw) || {})[config.token_field] || null; } catch (e) { return null; }
  }

  // A fresh one-time link for the token this browser holds (a reload of this page).
  async function freshLink() {
    const token = storedToken();
    if (!token) return null;
    for (let attempt = 0; ; attempt++) {
      let response = null;
      try {
        response = await fetch(config.handoff, { method: "POST", headers: { Authorization: "Bearer " + token } });
      } catch (e) { response = null; }
      if (response && response.status === 200) {
        const url = (await response.json()).url;
        return decodeURIComponent(url.slice(url.indexOf("#") + 1));
      }
      if (response && ![502, 503, 504].includes(response.status)) return null;
      await new Promise((resolve) => setTimeout(resolve, Math.min(500 * 2 ** attempt, 5000)));
    }
  }

  function reveal() {
    if (!loading.hidden) {
      loading.hidden = true;
      document.body.classList.add("revealed");
    }
  }

  // The 3D app's window (this page's, which the iframe fills) in CSS pixels, told to the 3D app
  // in its websocket URL (server/links.py VIEW_PARAM): it frames the first scene for the canvas
  // the docked side panel leaves, without waiting for the browser to report that canvas.
  function withView(link) {
    const url = new URL(link);
    const socket = url.searchParams.get("websocket");
    if (!socket) return link;
    const socketUrl = new URL(socket);
    const view = "view=" + Math.round(window.innerWidth) + "x" + Math.round(window.innerHeight);
    socketUrl.search = "?" + view + (socketUrl.search.length > 1 ? "&" + socketUrl.search.slice(1) : "");
    url.searchParams.set("websocket", socketUrl.toString());
    return url.toString();
  }

  function withRenderingSettings(link) {
    link = withView(link);
    if (!softwareWebGL()) return link;
    // The loading screen's bar then moves in steps (study.css): every frame of this page is drawn
    // by the CPU the 3D app starts on.
    document.body.classList.add("software-webgl");
    const ratio = Math.min(window.devicePixelRatio || 1, SOFTWARE_PIXEL_RATIO);
    return link + (link.includes("?") ? "&" : "?") + "fixedDpr=" + ratio;
  }

  function open(link) {
    const frame = document.createElement("iframe");
    frame.id = "simulator";
    frame.title = "3D scene";
    frame.src = withRenderingSettings(link);
    frame.setAttribute("allow", "fullscreen");
    const origin = new URL(link).origin;
    window.addEventListener("message", (event) => {
      if (event.source === frame.contentWindow && event.origin === origin && event.data === "tidysim:ready") {
        reveal();
        frame.focus();
      }
    });
    document.body.append(frame);
  }

  (async function () {
    const link = fromFragment.startsWith("http") ? fromFragment : await freshLink();
    if (link) open(link);
    else window.location.replace(config.back);
  })();
})();
