// The access token: taken from the page URL's fragment (#token=..., which never reaches a
// server log), kept for this tab in sessionStorage, and removed from the visible URL so it
// is not shoulder-read, bookmarked or pasted along with the address.

const KEY = "uw3hil.token";
let memory = null; // when storage is unavailable (some locked-down browser profiles)

function store(token) {
  memory = token;
  try {
    if (token === null) sessionStorage.removeItem(KEY);
    else sessionStorage.setItem(KEY, token);
  } catch {
    /* memory only */
  }
}

export function getToken() {
  try {
    return sessionStorage.getItem(KEY) ?? memory ?? "";
  } catch {
    return memory ?? "";
  }
}

export function takeTokenFromUrl() {
  const params = new URLSearchParams(location.hash.slice(1));
  const token = params.get("token");
  if (token) {
    store(token.trim());
    params.delete("token");
    const rest = params.toString();
    history.replaceState(history.state, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  }
  return getToken();
}

export const forgetToken = () => store(null);

// The small form shown without a token, or after the backend refused one (401).
export function askForToken(message, onToken) {
  const overlay = document.getElementById("token-form");
  const form = document.getElementById("token-dialog");
  const input = document.getElementById("token-input");
  const text = document.getElementById("token-message");
  text.textContent = message;
  text.dataset.kind = message.includes("refused") ? "error" : "";
  input.value = "";
  overlay.hidden = false;
  input.focus();
  form.onsubmit = (ev) => {
    ev.preventDefault();
    const token = input.value.trim();
    if (!token) {
      text.textContent = "The token is empty: paste the token for this station.";
      text.dataset.kind = "error";
      return;
    }
    store(token);
    overlay.hidden = true;
    form.onsubmit = null;
    onToken(token);
  };
}
