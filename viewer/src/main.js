// The report's 3D view: S_outer (with its texture), S_final and G, from GLB files embedded
// in the page as base64, drawn by three.js and turned with the mouse. Bundled with
// esbuild into one script (headfit/data/viewer/viewer.js) so the page opens offline.
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

function bytes(base64) {
  const s = atob(base64);
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out.buffer;
}

function parse(loader, base64) {
  return new Promise((resolve, reject) => loader.parse(bytes(base64), "", resolve, reject));
}

async function show(el) {
  const meshes = JSON.parse(document.getElementById(el.dataset.meshes).textContent);
  const width = el.clientWidth || 640;
  const height = el.clientHeight || 480;
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(width, height);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  el.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf4f4f4);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x666666, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  scene.add(sun);
  const loader = new GLTFLoader();
  const groups = {};
  for (const m of meshes) {
    const gltf = await parse(loader, m.glb);
    gltf.scene.traverse((o) => {
      if (o.isMesh && m.name === "G") {
        o.material = new THREE.MeshStandardMaterial({
          color: 0x8fa8c8, transparent: true, opacity: 0.45, depthWrite: false, side: THREE.DoubleSide,
        });
      }
    });
    groups[m.name] = gltf.scene;
    scene.add(gltf.scene);
  }
  // frame the head: its outer surface's bounding sphere
  const box = new THREE.Box3().setFromObject(groups.S_outer || groups.S_final || scene);
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const camera = new THREE.PerspectiveCamera(35, width / height, sphere.radius / 50, sphere.radius * 50);
  camera.position.copy(sphere.center).add(new THREE.Vector3(0, 0, sphere.radius * 3.2));
  sun.position.copy(camera.position);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(sphere.center);
  controls.update();
  function draw() {
    sun.position.copy(camera.position);
    renderer.render(scene, camera);
  }
  for (const box of el.parentElement.querySelectorAll("input[data-toggle]")) {
    const shown = groups[box.dataset.toggle];
    if (shown) shown.visible = box.checked; // the page decides what shows first
    box.addEventListener("change", () => {
      const g = groups[box.dataset.toggle];
      if (g) g.visible = box.checked;
      draw();
    });
  }
  controls.addEventListener("change", draw);
  draw();
  el.dataset.ready = "1";
}

for (const el of document.querySelectorAll(".headfit-view")) {
  show(el).catch((err) => {
    el.textContent = "3D view failed: " + err;
    el.dataset.ready = "error";
    console.error(err);
  });
}
