/* Every page (added by book/_ext/ekf_book/__init__.py): content wider than its column says that it scrolls.
 *
 * On a phone a display equation, a table, a code cell or a demo's frame can be wider than the
 * text column. Such a box scrolls sideways; this script gives it the class "ekf-scrolls", whose
 * style (custom.css) draws shadows at the edges that hide more content and a visible scroll bar,
 * makes it reachable with the keyboard (Tab, then the arrow keys) and names it for screen
 * readers. It runs after MathJax has typeset the page and again when the window is resized.
 *
 * A demo's player also gets a live description of its frame (for screen readers) and the page a
 * "Skip to the demo" link after the theme's skip link; the words a search result was opened for
 * are marked.
 */
(function () {
  "use strict";
  const SCROLLERS = [
    // MathJax's container of a display equation is the box that scrolls (the theme's style).
    ['mjx-container[display="true"]', "Equation"],
    ["div.math", "Equation"],
    ["span.math", "Formula"],
    [".pst-scrollable-table-container", "Table"],
    ["div.highlight pre", "Code"],
    [".ekf-frame-scroll", "Animation frame"],
  ];

  function wrapFrames() {
    // A demo's frame scrolls on its own, so that its controls stay in view under it.
    document.querySelectorAll(".cell_output .animation > img").forEach((img) => {
      const box = document.createElement("div");
      box.className = "ekf-frame-scroll";
      img.parentNode.insertBefore(box, img);
      box.appendChild(img);
    });
  }

  function describePlayers() {
    // A screen reader hears what a demo's frame shows as the slider or a button moves it: each
    // frame's description (data-ekf-frames, written by ekf_display.demos) becomes the frame's alt
    // text and the text of a polite live region under the controls.
    document.querySelectorAll(".cell_output .animation").forEach((anim) => {
      const img = anim.querySelector('img[id^="_anim_img"]');
      const slider = anim.querySelector("input.anim-slider");
      if (!img || !slider || anim.querySelector(".ekf-frame-status")) return;
      let frames = [];
      try {
        frames = JSON.parse(anim.dataset.ekfFrames || "[]");
      } catch (e) {
        frames = [];
      }
      const first = img.getAttribute("alt") || "";
      const status = document.createElement("p");
      status.className = "ekf-frame-status";
      status.setAttribute("role", "status");
      status.setAttribute("aria-live", "polite");
      anim.appendChild(status);
      let shown = -1;
      const say = () => {
        const i = Number(slider.value);
        if (i === shown) return;
        shown = i;
        const n = Number(slider.max) + 1;
        const what = frames[i] || (i === 0 ? first : "");
        status.textContent = `Frame ${i + 1} of ${n}${what ? ": " + what : ""}`;
        if (frames[i]) img.setAttribute("alt", `Animation frame ${i + 1} of ${n}: ${frames[i]}`);
      };
      // The player sets the frame's src for the slider, the buttons and playing alike.
      new MutationObserver(say).observe(img, { attributes: true, attributeFilter: ["src"] });
      slider.addEventListener("input", say);
      say();
    });
  }

  function skipToDemo() {
    // A second skip link after the theme's "Skip to main content": Tab, Tab, Enter puts the
    // keyboard on the first demo's slider, past the navigation and the prose.
    const main = document.getElementById("pst-skip-link");
    if (!main || !document.querySelector(".cell_output .animation input.anim-slider")) return;
    if (document.querySelector("a.ekf-skip-demo")) return;
    const link = document.createElement("a");
    link.className = "skip-link d-print-none ekf-skip-demo";
    link.href = "#";
    link.textContent = "Skip to the demo";
    link.addEventListener("click", (event) => {
      // The demo this screen shows (a two-panel demo's other form is hidden).
      const slider = [...document.querySelectorAll(".cell_output .animation input.anim-slider")].find(
        (s) => s.checkVisibility()
      );
      if (!slider) return;
      event.preventDefault();
      slider.closest(".animation").scrollIntoView({ block: "center" });
      slider.focus({ preventScroll: true });
    });
    main.after(link);
  }

  function highlightSearchedWords() {
    // A search result opens its page with ?highlight=<words> (ekf-search.js). Sphinx's
    // sphinx_highlight.js marks them only where its search code is absent, and the theme loads
    // that code on every page (for its search box): call it here, off the search page itself.
    if (typeof SphinxHighlight === "undefined" || document.getElementById("search-results")) return;
    if (!new URLSearchParams(window.location.search).get("highlight")) return;
    SphinxHighlight.highlightSearchWords();
  }

  function hint(box, scrolls) {
    // An image hides the edge shadows painted behind it: a frame that scrolls says so in words.
    const next = box.nextElementSibling;
    const has = next && next.classList.contains("ekf-scroll-hint");
    if (scrolls && !has) {
      const p = document.createElement("p");
      p.className = "ekf-scroll-hint";
      p.setAttribute("aria-hidden", "true");
      p.textContent = "⇆ The frame is wider than the screen: swipe or scroll it sideways.";
      box.after(p);
    } else if (!scrolls && has) {
      next.remove();
    }
  }

  function mark() {
    const counts = {};
    for (const [selector, what] of SCROLLERS) {
      document.querySelectorAll(selector).forEach((el) => {
        const scrolls = el.scrollWidth > el.clientWidth + 1;
        el.classList.toggle("ekf-scrolls", scrolls);
        // Chromium puts every scroll container with hidden overflow in the tab order, scrolling or
        // not: an inline formula (overflow-x: auto, overflow-y: hidden) was a Tab stop each, 33 of
        // the 71 before chapter 0's demo. Only a box that scrolls sideways is one.
        if (scrolls && el.getAttribute("tabindex") !== "0" && (!el.hasAttribute("tabindex") || el.dataset.ekfFocusable)) {
          el.setAttribute("tabindex", "0");
          el.dataset.ekfFocusable = "1";
        } else if (!scrolls && (el.dataset.ekfFocusable || !el.hasAttribute("tabindex"))) {
          el.setAttribute("tabindex", "-1");
          el.dataset.ekfFocusable = "0";
        }
        if (el.classList.contains("ekf-frame-scroll")) hint(el, scrolls);
        if (scrolls && !el.hasAttribute("aria-label") && !el.hasAttribute("role")) {
          el.setAttribute("role", "region");
          counts[what] = (counts[what] || 0) + 1;
          el.setAttribute("aria-label", `${what} ${counts[what]}, wider than the page: scroll sideways`);
          el.dataset.ekfNamed = "1";
        } else if (!scrolls && el.dataset.ekfNamed) {
          el.removeAttribute("role");
          el.removeAttribute("aria-label");
          delete el.dataset.ekfNamed;
        }
      });
    }
  }

  function afterMath() {
    // MathJax typesets after the page has loaded, and a box is only as wide as its typeset math
    // and its fonts (MathJax's own are fetched as it typesets): mark once both are done.
    const mj = window.MathJax;
    const typeset = mj && mj.startup && mj.startup.promise ? mj.startup.promise : Promise.resolve();
    typeset
      .then(() => (document.fonts ? document.fonts.ready : null))
      .then(() => {
        mark();
        document.documentElement.dataset.ekfScrollers = "ready";
      });
  }

  function start() {
    highlightSearchedWords();
    wrapFrames();
    describePlayers();
    skipToDemo();
    mark();
    if (document.readyState === "complete") afterMath();
    else window.addEventListener("load", afterMath);
    let pending = null;
    window.addEventListener("resize", () => {
      clearTimeout(pending);
      pending = setTimeout(mark, 150);
    });
    // The text column also narrows without a resize of the window: when the page grows past the
    // window's height as its images load, a vertical scroll bar takes its width. A code line that
    // fitted then scrolls; mark again whenever the column's size changes.
    if (window.ResizeObserver) {
      const column = document.querySelector("main") || document.body;
      new ResizeObserver(() => mark()).observe(column);
    }
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
