// What the pages take from outside their modules, for `tsc --checkJs` (scripts/test): uPlot,
// loaded by a classic <script> from web/vendor before the modules.
declare const uPlot: any;
