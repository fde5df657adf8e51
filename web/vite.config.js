// One self-contained HTML file (scripts and styles inlined): the service embeds it, and
// `grindvis detect --export-dir` writes it with a Detect inlined, to open with no server.
import { defineConfig } from 'vite';
import { viteSingleFile } from 'vite-plugin-singlefile';

export default defineConfig({
  plugins: [viteSingleFile()],
  build: {
    outDir: 'dist',
    emptyOutDir: true,
    target: 'es2022',
    reportCompressedSize: false,
  },
});
