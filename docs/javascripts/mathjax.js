// MathJax 3 for the formulas that pymdownx.arithmatex (generic mode) leaves in the pages.
// Loaded from a CDN only on a page that has formulas, when it is viewed: the build itself
// needs no network, and the notebook pages keep the MathJax their own template brings.
document.addEventListener("DOMContentLoaded", function () {
  if (!document.querySelector(".arithmatex")) {
    return;
  }
  window.MathJax = {
    tex: {
      inlineMath: [["\\(", "\\)"]],
      displayMath: [["\\[", "\\]"]],
      processEscapes: true,
      processEnvironments: true,
    },
    options: { ignoreHtmlClass: ".*|", processHtmlClass: "arithmatex" },
  };
  var script = document.createElement("script");
  script.src = "https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js";
  script.async = true;
  document.head.appendChild(script);
});
