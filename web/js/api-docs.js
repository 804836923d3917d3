// @ts-check
// The interactive API docs at /api-docs: Swagger UI (web/vendor/swagger-ui, a classic
// script that defines the global `SwaggerUIBundle`) on the document the daemon
// generates. "Authorize" takes a bearer token; showExtensions shows each operation's
// least role (x-armcal-role). No validator badge: it would send the document's URL to a
// server outside the cell.

window.ui = SwaggerUIBundle({
  url: "/api/v1/openapi.json",
  dom_id: "#swagger-ui",
  showExtensions: true,
  validatorUrl: null,
});
