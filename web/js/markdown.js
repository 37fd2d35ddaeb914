/* The Markdown of a campaign report (engine/campaign/report.py) as DOM
 * nodes: headings, paragraphs, tables, lists, fenced code, **bold**,
 * `inline code` and ![figures](name.png).  Every piece of text becomes a
 * text node, never markup, so whatever a report holds (a spec path, a
 * failed sample's reason) cannot inject HTML: there is nothing to escape.
 * Small and hand-made because that is all the report uses; a general
 * Markdown library would also need an HTML sanitiser beside it.
 *
 * ``figureUrl(name)`` turns an image's file name into the URL to load, or
 * null to show its alt text instead (an image outside the campaign). */

const HEADING = /^(#{1,6})\s+(.*)$/;
const LIST_ITEM = /^\s*(?:[-*+]|(\d+)[.)])\s+(.*)$/;
const TABLE_RULE = /^\|?\s*:?-{2,}:?\s*(\|\s*:?-{2,}:?\s*)*\|?\s*$/;
const INLINE = /(`+)([^`]|[^`][\s\S]*?[^`])\1(?!`)|\*\*(.+?)\*\*|!\[([^\]]*)\]\(([^)\s]+)\)|\[([^\]]+)\]\(([^)\s]+)\)/g;

export function renderMarkdown(text, {figureUrl = () => null, headingShift = 0} = {}) {
  const root = document.createDocumentFragment();
  const lines = String(text).replace(/\r\n?/g, "\n").split("\n");
  let i = 0;
  const inline = s => inlineNodes(s, figureUrl);
  while (i < lines.length) {
    const line = lines[i];
    if (!line.trim()) { i++; continue; }
    let m;
    if (line.startsWith("```")) {
      const code = [];
      for (i++; i < lines.length && !lines[i].startsWith("```"); i++) code.push(lines[i]);
      i++;
      const pre = document.createElement("pre");
      pre.append(node("code", code.join("\n")));
      root.append(pre);
    } else if ((m = HEADING.exec(line))) {
      const h = document.createElement(`h${Math.min(6, m[1].length + headingShift)}`);
      h.append(...inline(m[2].trim()));
      root.append(h);
      i++;
    } else if (line.trim().startsWith("|") && i + 1 < lines.length && TABLE_RULE.test(lines[i + 1].trim())) {
      const head = cells(line);
      const body = [];
      for (i += 2; i < lines.length && lines[i].trim().startsWith("|"); i++) body.push(cells(lines[i]));
      root.append(table(head, body, inline));
    } else if (LIST_ITEM.test(line)) {
      const ordered = Boolean(LIST_ITEM.exec(line)[1]);
      const list = document.createElement(ordered ? "ol" : "ul");
      for (; i < lines.length && (m = LIST_ITEM.exec(lines[i])); i++) {
        const li = document.createElement("li");
        li.append(...inline(m[2]));
        list.append(li);
      }
      root.append(list);
    } else {
      const para = [];
      for (; i < lines.length && lines[i].trim() && !startsBlock(lines, i); i++) para.push(lines[i].trim());
      const p = document.createElement("p");
      p.append(...inline(para.join(" ")));
      root.append(p);
    }
  }
  return root;
}

function startsBlock(lines, i) {
  const line = lines[i];
  return line.startsWith("```") || HEADING.test(line) || LIST_ITEM.test(line)
    || (line.trim().startsWith("|") && i + 1 < lines.length && TABLE_RULE.test(lines[i + 1].trim()));
}

/* The cells of a table row; ``\|`` is a bar inside a cell. */
function cells(line) {
  const s = line.trim().replace(/^\|/, "").replace(/\|$/, "");
  const out = [];
  let cell = "";
  for (let i = 0; i < s.length; i++) {
    if (s[i] === "\\" && s[i + 1] === "|") { cell += "|"; i++; }
    else if (s[i] === "|") { out.push(cell.trim()); cell = ""; }
    else cell += s[i];
  }
  out.push(cell.trim());
  return out;
}

function table(head, body, inline) {
  const t = document.createElement("table");
  const tr = document.createElement("tr");
  for (const c of head) { const th = document.createElement("th"); th.append(...inline(c)); tr.append(th); }
  t.createTHead().append(tr);
  const tbody = t.createTBody();
  for (const row of body) {
    const r = tbody.insertRow();
    head.forEach((_, j) => r.insertCell().append(...inline(row[j] ?? "")));
  }
  const wrap = document.createElement("div");
  wrap.className = "table-wrap";
  wrap.append(t);
  return wrap;
}

function node(tag, text) {
  const n = document.createElement(tag);
  n.textContent = text;
  return n;
}

function inlineNodes(s, figureUrl) {
  const out = [];
  let last = 0;
  for (const m of s.matchAll(INLINE)) {
    if (m.index > last) out.push(document.createTextNode(s.slice(last, m.index)));
    last = m.index + m[0].length;
    if (m[2] !== undefined) {
      out.push(node("code", m[2]));
    } else if (m[3] !== undefined) {
      const b = document.createElement("strong");
      b.append(...inlineNodes(m[3], figureUrl));
      out.push(b);
    } else if (m[5] !== undefined) {
      const url = figureUrl(m[5]);
      if (url) {
        const img = document.createElement("img");
        img.src = url;
        img.alt = m[4];
        img.title = m[4];
        img.loading = "lazy";
        img.dataset.figure = m[5];
        const full = document.createElement("a");    // the figure at full size, in a tab of its own
        full.href = url;
        full.target = "_blank";
        full.rel = "noopener";
        full.append(img);
        out.push(full);
      } else {
        out.push(document.createTextNode(`[figure ${m[4] || m[5]}]`));
      }
    } else {
      // a link: its text, and the target where it is a web address
      const href = /^https?:\/\//.test(m[7]) ? m[7] : figureUrl(m[7]);
      if (href) {
        const a = node("a", m[6]);
        a.href = href;
        a.rel = "noopener";
        a.target = "_blank";
        out.push(a);
      } else {
        out.push(document.createTextNode(m[6]));
      }
    }
  }
  if (last < s.length) out.push(document.createTextNode(s.slice(last)));
  return out;
}
