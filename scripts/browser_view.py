"""Drives `nerf view`'s page in headless Chromium (Debian's chromium and chromedriver, through
selenium; nothing is downloaded): the page receives a frame, a scripted drag changes the
camera and the next frame differs, choosing a training camera gives its still frame (saved as
PNG for the caller to compare with `nerf render`), keyframes save a camera_path.json that loads
back and plays in the page, and a screenshot of the page is written.

Usage: python3 scripts/browser_view.py URL OUT_DIR [--screenshot]
Writes OUT_DIR/still_camera0.png, OUT_DIR/page.png and prints one JSON line of what it saw.
With --screenshot it only waits for the first still frame, orbits a little and writes
OUT_DIR/page.png at 960x640 (the README's picture: `nerf view --run RUN`, then this).
"""
import base64, json, os, sys, time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select

url, out = sys.argv[1], sys.argv[2]
screenshot_only = "--screenshot" in sys.argv[3:]
os.makedirs(out, exist_ok=True)
options = webdriver.ChromeOptions()
options.binary_location = "/usr/bin/chromium"
for flag in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-dev-shm-usage", "--window-size=" + ("960,640" if screenshot_only else "640,480")]:
    options.add_argument(flag)
driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
seen = {}


def wait(predicate, what, timeout=60):
    end = time.time() + timeout
    while time.time() < end:
        value = driver.execute_script(predicate)
        if value:
            return value
        time.sleep(0.05)
    raise SystemExit(f"timed out waiting for {what}")


def still_bytes():
    """The last still frame's image file, as the page received it."""
    return base64.b64decode(driver.execute_script("""
        const u = window.nerfView.still; let s = "";
        for (let i = 0; i < u.length; i++) s += String.fromCharCode(u[i]);
        return btoa(s);"""))


try:
    driver.get(url)
    wait("return window.nerfView && window.nerfView.connected", "the socket")
    wait("return window.nerfView.frames.some(f => f.kind === 'still')", "a still frame")
    if screenshot_only:
        stage = driver.find_element(By.ID, "stage")
        ActionChains(driver).move_to_element(stage).click_and_hold().move_by_offset(60, 10).release().perform()
        time.sleep(0.5)
        wait("const l = window.nerfView.frames[window.nerfView.frames.length - 1]; return l.kind === 'still'", "the still after the drag")
        time.sleep(0.3)
        driver.save_screenshot(os.path.join(out, "page.png"))
        raise SystemExit(0)
    before = driver.execute_script("return window.nerfView.last.c2w")
    count = driver.execute_script("return window.nerfView.frames.length")
    stage = driver.find_element(By.ID, "stage")
    ActionChains(driver).move_to_element(stage).click_and_hold().move_by_offset(120, 30).release().perform()
    wait(f"return window.nerfView.frames.length > {count} && window.nerfView.last.seq > 1", "a frame after the drag")
    after = driver.execute_script("return window.nerfView.last.c2w")
    seen["drag_changed_camera"] = after != before

    Select(driver.find_element(By.ID, "camera")).select_by_index(1)  # the first training camera
    wait("return window.nerfView.frames.some(f => f.kind === 'still' && window.nerfView.last.camera)", "the camera's still frame")
    wait("const l = window.nerfView.frames[window.nerfView.frames.length - 1]; return l.kind === 'still'", "its still frame")
    still = still_bytes()
    open(os.path.join(out, "still_camera0.png"), "wb").write(still)
    seen["psnr_against_photo"] = driver.execute_script("return window.nerfView.last.psnr")

    driver.find_element(By.ID, "key").click()
    ActionChains(driver).move_to_element(stage).click_and_hold().move_by_offset(-150, 0).release().perform()
    time.sleep(0.3)
    driver.find_element(By.ID, "key").click()
    wait("return document.getElementById('keys').textContent === '2'", "two keyframes")
    driver.find_element(By.ID, "save").click()
    saved = wait("return window.nerfView.messages.find(m => m.type === 'saved')", "the saved path")
    seen["saved"] = saved["path"]
    seen["command"] = saved["command"]
    # The saved path loads back as the keyframes and plays in the page.
    driver.find_element(By.ID, "clear").click()
    wait("return document.getElementById('keys').textContent === '0'", "the keyframes cleared")
    driver.find_element(By.ID, "load").click()
    wait("return document.getElementById('keys').textContent === '2'", "the path loaded back")
    frames_before = driver.execute_script("return window.nerfView.count")
    driver.find_element(By.ID, "play").click()
    wait("return window.nerfView.messages.some(m => m.type === 'played')", "the path played", timeout=120)
    seen["played_frames"] = driver.execute_script(f"return window.nerfView.count - {frames_before}")
    Select(driver.find_element(By.ID, "mode")).select_by_visible_text("rgb")
    driver.find_element(By.ID, "frustums").click()
    time.sleep(1.0)
    driver.save_screenshot(os.path.join(out, "page.png"))
    print(json.dumps(seen))
finally:
    driver.quit()
