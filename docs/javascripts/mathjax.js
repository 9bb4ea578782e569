// MathJax 3 settings for the formulas pymdownx.arithmatex marks (generic mode): \( \) inline,
// \[ \] displayed, only inside elements of class "arithmatex". MathJax itself is served from
// assets/mathjax/ (copied from the django-static-mathjax package when the site is built).
window.MathJax = {
  tex: {
    inlineMath: [["\\(", "\\)"]],
    displayMath: [["\\[", "\\]"]],
    processEscapes: true,
    processEnvironments: true,
  },
  options: {
    ignoreHtmlClass: ".*|",
    processHtmlClass: "arithmatex",
  },
};
